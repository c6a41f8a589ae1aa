"""Regenerates docs/eval.png, the README's picture: the eval figure of a `make run`
(`uavjax eval` with its defaults, seed 0), so the picture is what a newcomer's first run
draws. Run from the repository root: python scripts/make_readme_figure.py [OVERRIDES]
(extra Hydra overrides go to `uavjax eval`; the default takes 6-7 minutes on 2 cores)."""

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(overrides: list[str]) -> None:
    with tempfile.TemporaryDirectory(prefix="uavjax-readme-") as tmp:
        run = Path(tmp) / "run"
        subprocess.run([sys.executable, "-m", "uavjax", "eval", "seed=0", "progress=false", *overrides,
                        f"hydra.run.dir={run}"], check=True)
        shutil.copyfile(run / "eval.png", ROOT / "docs" / "eval.png")
    print(f"wrote {ROOT / 'docs' / 'eval.png'}")


if __name__ == "__main__":
    main(sys.argv[1:])
