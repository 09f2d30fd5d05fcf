"""Render threads change speed, not files: a default site made on 1 and on 2 threads, timed and hashed.

    python tools/twin_threads.py [--site pier] [--run RUN]

Hashes every file but ``site.yaml`` (wall times) and the recording, as
``tests/twin/test_twin.py`` does; with ``--run`` also compares with ``RUN/data/sites/SITE``, a
pipeline run's site.
"""

import argparse
import hashlib
import time
from pathlib import Path

from lightsout.twin import generate_site


def digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(Path(root).rglob("*")):
        if p.is_file() and p.suffix != ".rrd" and p.name != "site.yaml":
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--site", default="pier")
    ap.add_argument("--run", type=Path, help="a clone where dvc repro has run")
    ap.add_argument("--out", type=Path, default=Path("/tmp/twin_threads"))
    a = ap.parse_args()
    out = {}
    for th in (1, 2):
        t = time.perf_counter()
        d = generate_site(a.out / f"{a.site}_t{th}", preset=a.site, scale="default", seed=0,
                          threads=th, overwrite=True)  # fmt: skip
        print(f"threads {th}: {time.perf_counter() - t:.1f} s", flush=True)
        out[th] = digest(d)
    print("identical:", out[1] == out[2])
    if a.run:
        print("same as the run's site:", digest(a.run / "data" / "sites" / a.site) == out[2])


if __name__ == "__main__":
    main()
