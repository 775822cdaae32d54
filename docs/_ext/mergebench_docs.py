"""Sphinx extension that generates part of the docs' sources before the build reads them.

Everything lands in ``docs/_generated/`` (ignored by git): nothing is hand-copied, so the pages
cannot drift from the code.

- ``cli.md``: the CLI reference, the ``--help`` text of every ``mergebench`` subcommand, taken
  from :func:`eval.cli.build_parser` (``tests/test_docs.py`` checks it against the real
  ``mergebench <cmd> --help``).
- ``img/``: a frame and a GIF of the environments, rendered from a seeded episode.
- ``tutorials/``: the notebooks of ``notebooks/``, executed by myst-nb during the build.
- ``results.md``: the results page, from a ``mergebench bench`` run made by the build (or the
  run in ``$MERGEBENCH_DOCS_BENCH`` when that names a finished bench output directory).
"""

from __future__ import annotations

import base64
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

DOCS = Path(__file__).resolve().parents[1]
ROOT = DOCS.parent
GEN = DOCS / "_generated"
HELP_COLUMNS = "100"


def cli_reference_text() -> str:
    """The Markdown CLI reference: ``mergebench --help`` and each subcommand's ``--help``."""
    os.environ["COLUMNS"] = HELP_COLUMNS
    from eval.cli import COMMANDS, build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    out = [
        "# Command-line reference",
        "",
        "Generated from the argument parser at build time (never hand-copied): each block is",
        "exactly what `mergebench <command> --help` prints.",
        "",
        "```text",
        parser.format_help().rstrip(),
        "```",
        "",
    ]
    for name in COMMANDS:
        if name not in sub.choices:
            continue
        out += [f"## `mergebench {name}`", "", "```text",
                sub.choices[name].format_help().rstrip(), "```", ""]
    return "\n".join(out)


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text() != text:  # keep mtimes stable for incremental builds
        path.write_text(text)


def _render_images() -> None:
    """A frame of the env at step 30 and a GIF of 80 steps of a seeded episode."""
    img = GEN / "img"
    if (img / "episode.gif").exists() and (img / "frame.png").exists():
        return
    img.mkdir(parents=True, exist_ok=True)
    import imageio.v3 as iio
    import numpy as np

    from merge_env.envs.parallel_env import RampMergeParallelEnv

    env = RampMergeParallelEnv(render_mode="rgb_array")
    env.reset(seed=3)
    frames = []
    for _ in range(80):
        actions = {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents}
        env.step(actions)
        frames.append(env.render())
        if not env.agents:
            break
    env.close()
    iio.imwrite(img / "frame.png", frames[min(30, len(frames) - 1)])
    iio.imwrite(img / "episode.gif", np.stack(frames[::2]), duration=200, loop=0)


def _copy_tutorials() -> None:
    dst = GEN / "tutorials"
    dst.mkdir(parents=True, exist_ok=True)
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        target = dst / nb.name
        if not target.exists() or target.read_bytes() != nb.read_bytes():
            shutil.copyfile(nb, target)


def _bench_dir() -> Path:
    given = os.environ.get("MERGEBENCH_DOCS_BENCH")
    if given:
        path = Path(given)
        if not (path / "results.json").is_file():
            raise RuntimeError(f"MERGEBENCH_DOCS_BENCH={given}: no results.json there")
        return path
    out = DOCS / "_build" / "bench"
    if not (out / "results.json").is_file():
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        subprocess.run([sys.executable, "-m", "eval.cli", "bench", "--out", str(out),
                        "--no-progress"], check=True, cwd=ROOT, env=env)
    return out


def results_page(bench: Path) -> str:
    """The results page: the bench's table and its plots (embedded, so the page is self-contained)."""
    table = (bench / "table.md").read_text().strip()
    lines = [
        "# Results",
        "",
        "Made by the docs build from a `mergebench bench` run on the embedded default data",
        "(`make bench` runs the same command). Reproduce with `mergebench bench --out bench_out`.",
        "",
    ]
    # the bench's own table starts with a title; keep its body
    body = table.split("\n", 1)[1] if table.startswith("#") else table
    lines += [body.strip(), ""]
    stats = bench / "stats.md"
    if stats.is_file():
        lines += ["## Merge statistics of the data set", "", stats.read_text().strip(), ""]
    pngs = sorted(bench.glob("*.png"))
    if pngs:
        lines += ["## Plots", ""]
    for png in pngs:
        data = base64.b64encode(png.read_bytes()).decode()
        lines += [f"### {png.stem.replace('_', ' ')}", "",
                  f'<img alt="{png.stem}" src="data:image/png;base64,{data}" width="640"/>', ""]
    return "\n".join(lines)


def generate(app: Any = None) -> None:
    """Write every generated source (``builder-inited`` hook)."""
    _write(GEN / "cli.md", cli_reference_text())
    _render_images()
    _copy_tutorials()
    _write(GEN / "results.md", results_page(_bench_dir()))


def setup(app: Any) -> dict[str, Any]:
    """Sphinx entry point of the extension."""
    app.connect("builder-inited", generate)
    return {"parallel_read_safe": True, "version": "1"}
