"""A wheel too large for one carry to a GPU machine, packed as parts that travel one per call.

Unpacks WHEEL, leaves out the paths that match --drop, packs the rest as one xz tarball and
cuts it into parts of at most --part-mb MB in OUT (default outputs/parts-NAME/), with a manifest
beside each: `NAME.tar.xz.partK` and `NAME.manifest` (the part count and the whole tarball's
sha256). On the GPU machine `scripts/device_setup.sh` gathers the parts that each call
carries in .whl/parts/ into /tmp/parts, and unpacks the tarball into /tmp/site once the
manifest's parts have all come and its sha256 matches. Calls on one machine in a row keep
/tmp, so the parts may come over several calls; a fresh machine starts the gathering again.

    python scripts/split_wheel.py WHEEL [--drop GLOB ...] [--part-mb 26] [--out DIR]

For warp-lang, whose wheel (149 MB) holds its CUDA library (warp.so, which compiles kernels by
the NVRTC inside it), a CPU compiler (warp-clang.so, loaded only where present) and its tests
and examples: `--drop 'warp/bin/warp-clang.so' 'warp/tests/*' 'warp/examples/*'` leaves
about 79 MB: three parts, each carried beside the MuJoCo wheels.
"""

from __future__ import annotations

import argparse
import fnmatch
import hashlib
import os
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("wheel", type=Path)
    ap.add_argument("--drop", nargs="*", default=[], help="glob of paths inside the wheel to leave out")
    ap.add_argument("--part-mb", type=float, default=26.5, help="most MB (1e6 bytes) in one part")
    ap.add_argument("--out", type=Path, default=None, help="folder of the parts (default outputs/parts-NAME)")
    args = ap.parse_args(argv)
    if not args.wheel.is_file():
        print(f"{args.wheel}: no such file; give the path of a downloaded .whl", file=sys.stderr)
        return 2
    if not zipfile.is_zipfile(args.wheel):
        print(f"{args.wheel}: not a wheel (zip) file; give the path of a downloaded .whl", file=sys.stderr)
        return 2
    out = args.out or Path("outputs") / f"parts-{args.wheel.name.split('-')[0]}"
    parts = pack(args.wheel, args.drop, int(args.part_mb * 1e6), out)
    for p in parts:
        print(f"{p}  {p.stat().st_size / 1e6:.1f} MB")
    print("copy one part and the manifest into .whl/parts/ before each call that carries .whl")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
