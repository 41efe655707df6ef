"""Text enhancement (filter, de-duplicate, score, rewrite) with the deterministic test embedder, and with MiniLM."""

from __future__ import annotations

import pytest
import torch

from anyskill.rewards import HashingEmbedder, OfflineScorer, minilm_available
from anyskill.rewards.text_enhancement import enhance_instructions

torch.set_num_threads(1)

ACTS = [{"texts": ["juggling"], "posecodes": ["raising both arms above the head", "standing still"]},
        {"texts": ["hopscotch"], "posecodes": ["standing on the left leg", "standing on the right leg"]}]  # fmt: skip


@pytest.fixture(scope="module")
def scorer():  # the posecodes' own texts only (no exemplars), so a phrase's own words match it under bag-of-words
    return OfflineScorer(embedder=HashingEmbedder(dim=256), activities=ACTS, exemplars=None)


def test_activity_is_rewritten_into_its_posecodes(scorer):
    (e,) = enhance_instructions(["juggling"], scorer)
    assert e.kept and e.text == "raising both arms above the head, standing still" and e.score > 0.9


def test_one_side_of_a_pair_and_the_named_side(scorer):
    assert enhance_instructions(["hopscotch"], scorer)[0].text == "standing on the left leg"
    assert enhance_instructions(["hopscotch, right"], scorer)[0].text.startswith("standing on the right leg")


def test_pose_clauses_are_kept_and_others_dropped(scorer):
    (e,) = enhance_instructions(["squatting down, xylophone quasar"], scorer)
    assert e.kept and e.text == "squatting down"


def test_filters_name_their_reason(scorer):
    res = enhance_instructions(["", "xylophone quasar zebra", "word " * 30, "juggling", "juggling!"], scorer)
    assert [e.kept for e in res] == [False, False, False, True, False]
    assert res[0].reason == "empty" and "no pose" in res[1].reason and "longer than" in res[2].reason
    assert res[4].duplicate_of == 3 and "repeats instruction 3" in res[4].reason


@pytest.mark.skipif(not minilm_available(), reason="all-MiniLM-L6-v2 weights absent")
def test_minilm_rewrites_the_papers_examples():
    res = enhance_instructions(["take a bow", "swing a golf club", "raise both arms", "raise two arms", "ponder philosophy"])
    assert "bending over at the waist" in res[0].text
    assert "holding both hands together off to one side" in res[1].text
    assert res[2].kept and res[2].text == "raise both arms"  # a pose instruction stays as written
    assert res[3].duplicate_of == 2 and not res[4].kept


def test_cli_says_in_one_line_when_minilm_is_missing(monkeypatch, tmp_path, capsys):
    from anyskill.cli import main

    monkeypatch.setenv("ANYSKILL_MINILM_DIR", str(tmp_path))  # an empty folder: no weights
    with pytest.raises(SystemExit) as err:
        main(["enhance-text", "jump high"])
    assert err.value.code == 2 and "ANYSKILL_MINILM_DIR" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="does not exist"):
        main(["enhance-text", "--file", str(tmp_path / "none.txt")])
