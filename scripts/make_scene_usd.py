"""Write the shipped interaction scenes (ball, door, chair, pillar) to assets_usd/scenes/.

Usage: python scripts/make_scene_usd.py [--out FOLDER]
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from anyskill.paths import scenes_dir  # noqa: E402
from anyskill.scene_usd import write_all_scenes  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(scenes_dir()), help="folder to write the .usda files to")
    for path in write_all_scenes(parser.parse_args().out):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
