"""CLIP scorer with a tiny random open_clip model built in the test (no weights are downloaded)."""

from __future__ import annotations

import json

import pytest
import torch

open_clip = pytest.importorskip("open_clip")

from anyskill.rewards.clip_scorer import ClipScorer, ClipUnavailable, clip_weights_cached, load_clip  # noqa: E402

TINY = {"embed_dim": 16, "vision_cfg": {"image_size": 32, "layers": 1, "width": 32, "patch_size": 16, "head_width": 16},
        "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 32, "heads": 2, "layers": 1}}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A registered tiny config and a checkpoint of a random model of it."""
    folder = tmp_path_factory.mktemp("clip")
    (folder / "anyskill-tiny-clip.json").write_text(json.dumps(TINY))
    open_clip.add_model_config(folder / "anyskill-tiny-clip.json")
    torch.manual_seed(0)
    model = open_clip.create_model("anyskill-tiny-clip")
    path = folder / "tiny.pt"
    torch.save(model.state_dict(), path)
    return model, path


class TestLoading:
    def test_loads_real_weights_from_a_checkpoint_file(self, tiny):
        model, path = tiny
        loaded, tokenizer = load_clip("anyskill-tiny-clip", checkpoint=path)
        for (k, a), b in zip(model.state_dict().items(), loaded.state_dict().values()):
            torch.testing.assert_close(a, b, msg=k)
        assert tokenizer(["hi"]).shape == (1, 77)

    def test_missing_checkpoint_is_named(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="nothere.pt"):
            load_clip(checkpoint=tmp_path / "nothere.pt")

    def test_unloadable_weights_are_one_clear_line(self):
        with pytest.raises(ClipUnavailable) as err:
            load_clip("ViT-B-32", pretrained="no-such-tag")  # fails before any download
        assert "ViT-B-32" in str(err.value) and "no-such-tag" in str(err.value) and "\n" not in str(err.value)

    def test_cache_probe_needs_no_network(self, monkeypatch, tmp_path):
        monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path))
        assert clip_weights_cached("ViT-B-32", "no-such-tag") is False


class TestScorer:
    def test_compiled_features_match_the_eager_ones(self, tiny):
        model, _ = tiny
        scorer = ClipScorer(model, open_clip.get_tokenizer("ViT-B-32"))
        images = torch.rand(3, 32, 32, 3, generator=torch.Generator().manual_seed(1))
        want = scorer.encode_images(images)
        assert scorer.compile() is scorer and scorer.compiled
        torch.testing.assert_close(scorer.encode_images(images), want, atol=1e-4, rtol=1e-4)
        assert scorer.compiled  # it did not fall back
        assert not scorer.compile(False).compiled

    def test_a_failed_compile_falls_back_to_eager_in_one_line(self, tiny, monkeypatch):
        def broken(*args):
            raise RuntimeError("no backend here\nlong compiler trace")

        monkeypatch.setattr(torch, "compile", lambda fn, **kw: broken)
        said = []
        scorer = ClipScorer(tiny[0], open_clip.get_tokenizer("ViT-B-32")).compile(log=said.append)
        images = torch.rand(2, 32, 32, 3)
        torch.testing.assert_close(scorer.encode_images(images), scorer._encode(images))
        assert not scorer.compiled and len(said) == 1 and "RuntimeError: no backend here" in said[0]

    def test_images_are_normalised_with_clips_mean_and_std(self, tiny):
        model, _ = tiny
        scorer = ClipScorer(model, open_clip.get_tokenizer("ViT-B-32"))
        mean = torch.tensor(open_clip.OPENAI_DATASET_MEAN)
        images = mean.view(1, 1, 1, 3).expand(2, 32, 32, 3)  # an image of CLIP's mean colour -> zeros
        torch.testing.assert_close(scorer.preprocess(images), torch.zeros(2, 3, 32, 32), atol=1e-6, rtol=0)
        assert scorer.preprocess(torch.rand(2, 64, 48, 3)).shape == (2, 3, 32, 32)  # resized to the model's input

    def test_features_are_unit_and_cosines_bounded(self, tiny):
        model, _ = tiny
        scorer = ClipScorer(model, open_clip.get_tokenizer("ViT-B-32"))
        img = scorer.encode_images(torch.rand(3, 32, 32, 3))
        txt = scorer.text_features(["raise both arms", "jump"])
        torch.testing.assert_close(img.norm(dim=-1), torch.ones(3))
        torch.testing.assert_close(txt.norm(dim=-1), torch.ones(2))
        assert (img @ txt.T).abs().max() <= 1.0 + 1e-5

    def test_empty_and_too_long_texts_are_refused(self, tiny):
        model, _ = tiny
        scorer = ClipScorer(model, open_clip.get_tokenizer("ViT-B-32"))
        with pytest.raises(ValueError, match="empty"):
            scorer.text_features([" "])
        with pytest.raises(ValueError, match="77"):
            scorer.text_features(["jump " * 90])

    def test_pure_bf16_agrees_with_float32(self, tiny):
        import copy

        model, _ = tiny
        tok = open_clip.get_tokenizer("ViT-B-32")
        ref, pure = ClipScorer(model, tok), ClipScorer(copy.deepcopy(model), tok, pure_bf16=True)
        assert next(pure.model.parameters()).dtype == torch.bfloat16 and next(model.parameters()).dtype == torch.float32
        images = torch.rand(4, 32, 32, 3, generator=torch.Generator().manual_seed(0))
        assert (ref.encode_images(images) * pure.encode_images(images)).sum(-1).min() > 0.99
        texts = ["raise both arms", "jump"]
        assert (ref.text_features(texts) * pure.text_features(texts)).sum(-1).min() > 0.99
