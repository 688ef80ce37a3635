"""The documented offline install of coild_client, done as a user does it: python/README.md's
install lines, read from the README and run unchanged in a fresh directory (HOME there, so
`~/coild-venv` is new; no PYTHONPATH; Debian's /usr/bin first on PATH; no package index), then the
README's example, run by the venv's python against a running coild (the built-in simulated
facility). The package is installed from a copy of python/, so the source tree stays clean.

Environment: COILD names coild (default build/daemon/coild). Run with /usr/bin/python3 -m pytest.
"""
import ast
import os
import re
import shutil
import subprocess
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "daemon"))
from coild_test_support import PYTHON_DIR, REPO, start_coild  # noqa: E402

COILD = os.environ.get("COILD", os.path.join(REPO, "build", "daemon", "coild"))
README = os.path.join(PYTHON_DIR, "README.md")
TARGET_NT = [10000.0, 0.0, 0.0]  # what the example's field_set asks for


def readme_block(after, language=""):
    """The first fenced block of `language` after the first line starting with `after`."""
    with open(README, encoding="utf-8") as f:
        text = f.read()
    start = next(m.start() for m in re.finditer(r"^" + re.escape(after), text, re.M))
    block = re.compile(r"^```" + language + r"\n(.*?)^```$", re.M | re.S).search(text, start)
    assert block, f"no ```{language} block after {after!r} in {README}"
    return block.group(1)


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The README's offline install, run by bash from the root of a copy of the package."""
    home = tmp_path_factory.mktemp("home")
    root = tmp_path_factory.mktemp("repo")
    # copytree follows symlinks: coild_client/VERSION arrives as the repository's VERSION.
    shutil.copytree(PYTHON_DIR, root / "python",
                    ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    env = {"HOME": str(home), "PATH": "/usr/bin:/bin", "LANG": "C.UTF-8",
           "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
    lines = readme_block("Offline (no package index)")
    assert "--no-index" in lines and "~/coild-venv" in lines, lines
    run = subprocess.run(["bash", "-euo", "pipefail", "-c", lines], cwd=root, env=env,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, f"the README's install failed:\n{run.stdout}\n{run.stderr}"
    return home / "coild-venv" / "bin" / "python", env


def test_the_venv_imports_the_installed_package_at_the_repository_version(installed):
    python, env = installed
    # -I: neither PYTHONPATH nor the working directory can supply the package.
    where = subprocess.run(
        [python, "-I", "-c", "import coild_client; print(coild_client.__file__); "
         "print(coild_client.__version__)"],
        cwd="/", env=env, capture_output=True, text=True, timeout=60)
    assert where.returncode == 0, where.stderr
    path, version = where.stdout.split()
    assert path.startswith(str(python.parent.parent / "lib")), path
    with open(os.path.join(REPO, "VERSION"), encoding="utf-8") as f:
        assert version == f.read().strip()


def test_the_readme_example_runs_in_the_venv_against_coild(installed):
    python, env = installed
    example = readme_block("## Example", "python")
    assert example.count("7700") == 1, example
    daemon = start_coild(COILD)
    try:
        run = subprocess.run([python, "-I", "-c", example.replace("7700", str(daemon.port))],
                             cwd="/", env=env, capture_output=True, text=True, timeout=240)
    finally:
        assert daemon.stop() == 0, daemon.log()
    assert run.returncode == 0, f"{run.stdout}\n{run.stderr}\n{daemon.log()}"
    lines = run.stdout.splitlines()
    # The reference magnetometer's reading of the field set: within 20 nT of the target.
    field = ast.literal_eval(lines[0])
    assert max(abs(f - t) for f, t in zip(field, TARGET_NT)) < 20.0, field
    # Progress to the last of the 20 points, then the fit's three offsets.
    assert any(re.fullmatch(r"done 20/20, \d+ s left", line) for line in lines[1:-1]), lines
    offsets = ast.literal_eval(lines[-1])
    assert len(offsets) == 3 and all(isinstance(v, float) for v in offsets), offsets
