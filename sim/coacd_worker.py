"""Child-process entry point for CoACD: ``python -m sim.coacd_worker IN.npz OUT.npz``.

IN holds ``vertices`` (V, 3) float64, ``faces`` (F, 3) int32 and ``params``
(a JSON string of run_coacd keyword arguments); OUT receives ``v<k>`` and
``f<k>`` arrays for each piece k. Run by sim.decompose, never imported by it.
"""

from __future__ import annotations

import json
import sys

import numpy as np

from sim.decompose import COACD_LOG_LEVEL


def main(argv: list[str]) -> int:
    import coacd
    src, dst = argv
    data = np.load(src)
    params = json.loads(str(data["params"]))
    coacd.set_log_level(COACD_LOG_LEVEL)
    parts = coacd.run_coacd(coacd.Mesh(data["vertices"], data["faces"]), **params)
    arrays = {}
    for k, (v, f) in enumerate(parts):
        arrays[f"v{k}"] = np.asarray(v, dtype=np.float64)
        arrays[f"f{k}"] = np.asarray(f, dtype=np.int64)
    with open(dst, "wb") as fh:
        np.savez(fh, **arrays)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
