"""Benchmark: milliseconds per bandit iteration on 250 arms, per policy.

On the bundled bunny with 250 antipodal grasps, each policy runs 2,000 iterations
twice with the same bandit stream: first on the lazy oracle, which evaluates force
closure on demand (the n-th pull of arm k is draw n of grasp k, 64 draws at a time),
then on a table oracle over the closures the first run computed, which times the
policy alone. Both runs must give the same trace. The per-arm reference loop is timed
on a few iterations for the ratio. The kernel uses the default KernelWeights. Published
(Mahler et al. 2016): 16, 17 and 22 ms an iteration for uniform allocation, Thompson
sampling and Dex-Net 1.0. Target: 0.2 ms.

    .venv/bin/python -m experiments.bench.bandits
"""

from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import time  # noqa: E402

import numpy as np  # noqa: E402

from experiments.run.objects import load_manifest  # noqa: E402
from planning.bandits import (BanditConfig, LazyClosureOracle, TableOracle, bandit_rng, run_bandit,  # noqa: E402
                              run_bandit_reference)
from planning.features import grasp_features  # noqa: E402
from planning.grasp import AntipodalConfig, sample_antipodal  # noqa: E402
from planning.mesh import PrepareConfig, prepare_file  # noqa: E402
from planning.noise import NoiseModel  # noqa: E402
from planning.priors import KernelWeights, PriorObject, ccbp_prior, kernel_matrix  # noqa: E402

ARMS, ITERATIONS, REFERENCE_ITERATIONS, NEIGHBOURS = 250, 2000, 40, 10
PUBLISHED_MS = {"uniform": 16.0, "thompson": 17.0, "correlated thompson (Dex-Net 1.0)": 22.0}


def _timed(fn):
    start = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start


def main() -> None:
    source = next(s for s in load_manifest() if s.name == "bunny")
    obj = prepare_file(source.path, "bunny", PrepareConfig(scale=source.scale))
    grasps = sample_antipodal(obj, AntipodalConfig(n_grasps=ARMS), seed=0)
    k = len(grasps)
    noise = NoiseModel()
    print(f"bunny: {k} antipodal grasps, {ITERATIONS} iterations per run, one core")

    feats, t_feat = _timed(lambda: grasp_features(obj, grasps))
    weights = KernelWeights()
    kernel, t_kern = _timed(lambda: kernel_matrix(feats, feats, weights))
    rng = np.random.default_rng(0)
    neighbours = [PriorObject(f"n{i}", feats, rng.normal(size=100) * 0.1, rng.integers(0, 101, k).astype(float),
                              np.full(k, 100.0)) for i in range(NEIGHBOURS)]
    _, t_prior = _timed(lambda: ccbp_prior(feats, np.zeros(100), neighbours, weights))
    print(f"setup: grasp features {t_feat * 1e3:.0f} ms, {k}x{k} kernel {t_kern * 1e3:.1f} ms, "
          f"CCBP prior from {NEIGHBOURS} objects x {k} grasps {t_prior * 1e3:.0f} ms "
          f"(mean kernel entry {kernel.mean():.3f})")

    runs = [("uniform", "uniform", None), ("thompson", "thompson", None),
            ("correlated thompson (Dex-Net 1.0)", "thompson", kernel),
            ("bayes-ucb", "bayes_ucb", None), ("correlated bayes-ucb", "bayes_ucb", kernel)]
    print(f"\n{'policy':36s} {'policy only':>12s} {'with lazy FC':>13s} {'reference':>10s} "
          f"{'ref/fast':>9s} {'published':>10s} {'draws eval.':>12s}")
    for label, policy, kern in runs:
        cfg = BanditConfig(policy=policy, n_iterations=ITERATIONS)
        lazy = LazyClosureOracle(obj, grasps, noise, seed=0)
        with_fc, t_lazy = _timed(lambda: run_bandit(lazy, k, cfg, bandit_rng(0, "bunny", 0), kernel=kern))
        table = TableOracle(lazy.cached)
        best = np.inf
        for _ in range(3):
            alone, t_alone = _timed(lambda: run_bandit(table, k, cfg, bandit_rng(0, "bunny", 0), kernel=kern))
            best = min(best, t_alone)
        if not (np.array_equal(alone.arms, with_fc.arms) and np.array_equal(alone.best_lcb, with_fc.best_lcb)):
            raise RuntimeError(f"{label}: the table run differs from the lazy run")
        ref_cfg = BanditConfig(policy=policy, n_iterations=REFERENCE_ITERATIONS)
        _, t_ref = _timed(lambda: run_bandit_reference(table, k, ref_cfg, bandit_rng(0, "bunny", 0), kernel=kern))
        ms_alone = best / ITERATIONS * 1e3
        ms_ref = t_ref / REFERENCE_ITERATIONS * 1e3
        published = PUBLISHED_MS.get(label)
        print(f"{label:36s} {ms_alone:9.4f} ms {t_lazy / ITERATIONS * 1e3:10.4f} ms {ms_ref:7.2f} ms "
              f"{ms_ref / ms_alone:8.0f}x {f'{published:.0f} ms' if published else '-':>10s} {lazy.evaluated:12,d}")
    print(f"\ntarget: under 0.2 ms an iteration; the reference loop is timed on {REFERENCE_ITERATIONS} iterations")


if __name__ == "__main__":
    main()
