"""Child-process entry point for CoACD: ``python -m sim.coacd_worker IN.npz OUT.npz``.

IN holds, for each mesh k to decompose, ``vertices<k>`` (V, 3) float64, ``faces<k>`` (F, 3) int32 and
``params<k>`` (a JSON string of run_coacd keyword arguments); OUT receives ``v<k>_<j>`` and ``f<k>_<j>``
arrays for piece j of mesh k. One process for all the meshes of an object: CoACD's import and the
interpreter's start cost more than a small mesh's decomposition. Run by sim.decompose, never imported by it.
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
    coacd.set_log_level(COACD_LOG_LEVEL)
    arrays = {}
    for k in range(sum(name.startswith("params") for name in data.files)):
        params = json.loads(str(data[f"params{k}"]))
        parts = coacd.run_coacd(coacd.Mesh(data[f"vertices{k}"], data[f"faces{k}"]), **params)
        for j, (v, f) in enumerate(parts):
            arrays[f"v{k}_{j}"] = np.asarray(v, dtype=np.float64)
            arrays[f"f{k}_{j}"] = np.asarray(f, dtype=np.int64)
    with open(dst, "wb") as fh:
        np.savez(fh, **arrays)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
