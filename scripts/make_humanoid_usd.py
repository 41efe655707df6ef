"""Write assets_usd/humanoid.usda from the data folder's MJCF humanoid.

Usage: python scripts/make_humanoid_usd.py [--mjcf PATH] [--out PATH]
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from anyskill.asset import load_humanoid_spec  # noqa: E402
from anyskill.humanoid_usd import write_humanoid_usd  # noqa: E402
from anyskill.paths import humanoid_usd_path  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mjcf", default=None, help="source MJCF (default: $ANYSKILL_DATA/assets/amp_humanoid.xml)")
    parser.add_argument("--out", default=str(humanoid_usd_path()), help="USD file to write")
    args = parser.parse_args()
    spec = load_humanoid_spec(args.mjcf)
    print(f"wrote {write_humanoid_usd(spec, args.out)} ({len(spec.bodies)} bodies, {len(spec.dofs)} DOF)")


if __name__ == "__main__":
    main()
