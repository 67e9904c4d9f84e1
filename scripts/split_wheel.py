"""A wheel too large for one carry to a GPU machine, packed as parts that travel one per call.

Unpacks WHEEL, leaves out the paths that match --drop, packs the rest as one xz tarball and
cuts it into parts of at most --part-mb MB in OUT (default outputs/parts-NAME/), with a manifest
beside each: `NAME.tar.xz.partK` and `NAME.manifest` (the part count and the whole tarball's
sha256). On the GPU machine `scripts/device_setup.sh` gathers the parts that each call
carries in .whl/parts/ into /tmp/parts, and unpacks the tarball into /tmp/site once the
manifest's parts have all come and its sha256 matches. Calls on one machine in a row keep
/tmp, so the parts may come over several calls; a fresh machine starts the gathering again.

    python scripts/split_wheel.py WHEEL [--drop GLOB ...] [--part-mb 26] [--out DIR] [--beside WHEEL ...]

With --beside, it also makes DIR/carryK for each part K: those wheels, the manifest and
part K, a folder to carry as .whl in the K-th call of a row on one machine.

For warp-lang, whose wheel (149 MB) holds its CUDA library (warp.so, which compiles kernels by
the NVRTC inside it), a CPU compiler (warp-clang.so, loaded only where present) and its tests
and examples: `--drop 'warp/bin/warp-clang.so' 'warp/tests/*' 'warp/examples/*'` leaves
about 79 MB: three parts, each carried beside the MuJoCo wheels; or, with `--part-mb 40
--beside` the five wheels the benchmarks import (mujoco, mujoco-core, mujoco-mjx, glfw,
trimesh; 18 MB), two carry folders of about 56 MiB.
"""

from __future__ import annotations

import argparse
import fnmatch
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path


def pack(wheel: Path, drop: list[str], part_bytes: int, out: Path) -> list[Path]:
    """The parts and manifest of `wheel` without the `drop` paths, written to `out`."""
    name = wheel.name.split("-")[0]
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        with zipfile.ZipFile(wheel) as z:
            kept = [i for i in z.namelist() if not any(fnmatch.fnmatch(i, g) for g in drop)]
            z.extractall(tmp, kept)
        tarball = Path(tmp) / f"{name}.tar.xz"
        top = sorted({p.split("/")[0] for p in kept})
        subprocess.run(["tar", "-cJf", str(tarball), "-C", tmp, *top], check=True,
                       env=os.environ | {"XZ_OPT": "-9e -T0"})
        blob = tarball.read_bytes()
    count = -(-len(blob) // part_bytes)
    parts = []
    for k in range(count):
        path = out / f"{name}.tar.xz.part{k + 1}"
        path.write_bytes(blob[k * part_bytes:(k + 1) * part_bytes])
        parts.append(path)
    (out / f"{name}.manifest").write_text(f"{count} {hashlib.sha256(blob).hexdigest()}\n")
    return parts


def carries(parts: list[Path], manifest: Path, beside: list[Path], out: Path) -> list[Path]:
    """A folder per part, `out`/carryK, each holding the `beside` wheels and parts/ with the
    manifest and part K: each carried as .whl in one call of a row on one machine."""
    dirs = []
    for k, part in enumerate(parts, 1):
        d = out / f"carry{k}"
        shutil.rmtree(d, ignore_errors=True)
        (d / "parts").mkdir(parents=True)
        for wheel in beside:
            shutil.copy2(wheel, d / wheel.name)
        shutil.copy2(manifest, d / "parts" / manifest.name)
        shutil.copy2(part, d / "parts" / part.name)
        dirs.append(d)
    return dirs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("wheel", type=Path)
    ap.add_argument("--drop", nargs="*", default=[], help="glob of paths inside the wheel to leave out")
    ap.add_argument("--part-mb", type=float, default=26.5, help="most MB (1e6 bytes) in one part")
    ap.add_argument("--out", type=Path, default=None, help="folder of the parts (default outputs/parts-NAME)")
    ap.add_argument("--beside", type=Path, nargs="*", default=[],
                    help="wheels to carry with each part: makes OUT/carryK, one folder per call, to carry as .whl")
    args = ap.parse_args(argv)
    if missing := [w for w in args.beside if not w.is_file()]:
        print(f"--beside {missing[0]}: no such file; give the paths of the wheels to carry", file=sys.stderr)
        return 2
    if not args.wheel.is_file():
        print(f"{args.wheel}: no such file; give the path of a downloaded .whl", file=sys.stderr)
        return 2
    if not zipfile.is_zipfile(args.wheel):
        print(f"{args.wheel}: not a wheel (zip) file; give the path of a downloaded .whl", file=sys.stderr)
        return 2
    name = args.wheel.name.split("-")[0]
    out = args.out or Path("outputs") / f"parts-{name}"
    parts = pack(args.wheel, args.drop, int(args.part_mb * 1e6), out)
    for p in parts:
        print(f"{p}  {p.stat().st_size / 1e6:.1f} MB")
    if not args.beside:
        print("copy one part and the manifest into .whl/parts/ before each call that carries .whl")
        return 0
    for d in carries(parts, out / f"{name}.manifest", args.beside, out):
        size = sum(f.stat().st_size for f in d.rglob("*") if f.is_file())
        print(f"{d}  {size / 2**20:.1f} MiB: carry it as .whl in call {d.name[5:]} of {len(parts)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
