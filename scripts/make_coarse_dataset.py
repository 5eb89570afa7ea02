"""Generate the coarse datasets in data/shapes/ (paper §3.3 training data, made in code).

    python scripts/make_coarse_dataset.py            # seed 0, k = 16 and 32, 200 train + 40 test
    python scripts/make_coarse_dataset.py --check    # write twice (to a temp dir) and compare sha256

Prints one line per file: name, size in bytes, sha256 (record them in data/README.md).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from artdeco_lite.toy.datasets import DATA_DIR, sha256_of, write_coarse_dataset
from artdeco_lite.toy.shapes import CATEGORIES


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")
    ap.add_argument("--out", type=Path, default=DATA_DIR, help=f"output folder (default {DATA_DIR})")
    ap.add_argument("--ks", type=int, nargs="+", default=[16, 32], help="resolutions (default 16 32)")
    ap.add_argument("--categories", nargs="+", default=list(CATEGORIES), choices=CATEGORIES)
    ap.add_argument("--n-train", type=int, default=200)
    ap.add_argument("--n-test", type=int, default=40)
    ap.add_argument("--check", action="store_true", help="also regenerate into a temp dir and compare sha256")
    a = ap.parse_args(argv)
    t0, total, ok = time.time(), 0, True
    for k in a.ks:
        for c in a.categories:
            p = write_coarse_dataset(c, k, a.out, a.seed, a.n_train, a.n_test)
            digest, size = sha256_of(p), p.stat().st_size
            total += size
            line = f"{p.name:<20} {size:>9} B  sha256 {digest}"
            if a.check:
                with tempfile.TemporaryDirectory() as tmp:
                    same = sha256_of(write_coarse_dataset(c, k, tmp, a.seed, a.n_train, a.n_test)) == digest
                ok &= same
                line += "  regenerated: " + ("identical" if same else "DIFFERENT")
            print(line, flush=True)
    print(f"total {total} B in {time.time() - t0:.1f} s")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
