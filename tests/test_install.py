"""The package installs: a wheel built from this checkout, installed into a fresh virtual
environment, runs `mjx-pursuit eval` from another directory and finds its default scene as
package data, importing the installed copy and not this checkout."""

import json
import os
import re
import shutil
import site
import subprocess
import sys
import venv
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _builds_wheels_here() -> bool:
    """Whether the running environment's setuptools builds a wheel by itself (from 70.1;
    before that with the `wheel` package), so the build needs no package index."""
    try:
        setuptools = tuple(int(x) for x in re.findall(r"\d+", metadata.version("setuptools"))[:2])
    except metadata.PackageNotFoundError:
        return False
    if setuptools >= (70, 1):
        return True
    try:
        metadata.version("wheel")
    except metadata.PackageNotFoundError:
        return False
    return setuptools >= (68, 0)


def _run(cmd, **kw):
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)
    assert r.returncode == 0, f"{cmd} exited {r.returncode}:\n{r.stdout}\n{r.stderr}"
    return r.stdout


def test_wheel_installs_and_eval_finds_the_packaged_scene(tmp_path):
    # Build from a copy of what the wheel is made of, so the checkout gets no build/ folder.
    src = tmp_path / "src"
    src.mkdir()
    for name in ["pyproject.toml", "README.md"]:
        shutil.copy2(ROOT / name, src / name)
    shutil.copytree(ROOT / "mjx_pursuit", src / "mjx_pursuit", ignore=shutil.ignore_patterns("__pycache__"))
    wheels = tmp_path / "wheels"
    isolation = ["--no-build-isolation"] if _builds_wheels_here() else []  # else pip fetches setuptools
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", *isolation, "-w", str(wheels), str(src)])
    (wheel,) = wheels.glob("mjx_pursuit-*.whl")

    # A bare venv gets the wheel by this environment's pip. A venv made from a venv's
    # interpreter with --system-site-packages would see the base interpreter's packages,
    # not this environment's, so the dependencies (jax, mujoco, ...) come from a .pth that
    # lists this environment's site-packages, written after the install: its own .pth files
    # (an editable install of this checkout among them) are not run from there.
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=False)
    python = env_dir / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps", "--no-index",
          str(wheel)])
    purelib = Path(_run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).strip())
    (purelib / "_outer_site.pth").write_text("\n".join(site.getsitepackages()) + "\n")

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    where = _run([str(python), "-c", "import mjx_pursuit; print(mjx_pursuit.__file__)"], cwd=elsewhere, env=env)
    assert Path(where.strip()).is_relative_to(env_dir), where

    out = _run([str(env_dir / "bin" / "mjx-pursuit"), "eval", "--method", "apf", "--episodes", "8"],
               cwd=elsewhere, env=env)
    summary = json.loads(out.strip().splitlines()[-1])
    assert 0.0 <= summary["success_rate"]["mean"] <= 1.0 and summary["episodes"] == 8
    assert Path(summary["scene"]).is_relative_to(purelib / "mjx_pursuit" / "models"), summary["scene"]
