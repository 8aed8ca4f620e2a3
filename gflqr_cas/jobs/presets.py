"""The training presets, as plain data in one place.

Kept free of heavy imports so that ``gflqr-cas train --help`` can state each
preset's real values without loading the numerics; :mod:`gflqr_cas.jobs.train`
turns an entry into :class:`~gflqr_cas.training.GASettings`.
"""

from __future__ import annotations

#: Preset name to the GASettings fields it sets (the others keep their defaults).
PRESETS: dict[str, dict[str, int | str | bool]] = {
    # The default run (docs/design.md, "Training search: what bought what"): a CMA-ES
    # stage of 400,000 evaluations on the odd-symmetric genome (rounded to the grid),
    # two instances raced by successive halving (200,000 each, then 200,000 for the
    # better: every seed 0-4 ends within 0.8611-0.8641; with four instances the first
    # cut came after 33,000 evaluations each, and seed 3 lost its good start and
    # stalled at 0.876; with two at 240,000, seed 1 stalled at 0.877), whose best
    # chromosomes seed the paper's island GA at paper island size for 40 generations,
    # scored on one case per mirror class (0.47 of the CPU time of 88 cases), with a
    # coordinate-descent polish of the run's best when the GA crawls.
    # The GA-only default of before (300 generations) ended at 0.903 on seed 0.
    "default": {
        "pop_size": 112,
        "islands": 4,
        "generations": 40,
        "symmetry": "odd",
        "mirror_cases": True,
        "local_every": 5,
        "cma_evaluations": 400000,
        "cma_strategies": 2,
        # A converged instance restarts at its own best (step 0.05), not from the
        # start with a doubled population: on seeds 0-4 it never lost (0, -0.0018,
        # -0.0009, 0, 0) and the median went from 0.8628 to 0.8623 (session 9).
        "cma_restart": "local",
    },
    # The embedded quick run: 12 to 13 CPU-minutes of GA on 2 cores (the
    # baseline for the paper's arm ships with the package), and below 1 (better than
    # per-case optimal static LQR on average). It searches mirror-symmetric trees:
    # with few generations the full 222-gene search is a lottery (1.08 and 0.91 after
    # 250 generations for seeds 0 and 1), the 116-gene odd-symmetric one less so; 250
    # generations still gave 0.90, 0.91 and 0.997, hence 800 (see docs/design.md).
    "quick": {"pop_size": 24, "islands": 4, "generations": 800, "symmetry": "odd"},
    # Beyond the paper, labelled as such: the default search on the ``fine`` tree
    # (consequents and bounds on 1,001-level grids, gflqr_cas.fuzzy.TREES), which the
    # CMA-ES stage can move almost continuously. Its relaxation reached 0.846 on seed 0
    # in 60,000 evaluations, where the paper's tree is bounded near 0.82 (docs/design.md).
    "fine": {
        "pop_size": 112,
        "islands": 4,
        "generations": 20,
        "symmetry": "odd",
        "mirror_cases": True,
        "local_every": 5,
        "cma_evaluations": 300000,
    },
    # The paper's run: 112 chromosomes, 4 populations, 1,500 generations, full tree.
    "paper": {"pop_size": 112, "islands": 4, "generations": 1500, "symmetry": "none"},
}

#: Presets that train another tree than the paper's (gflqr_cas.fuzzy.TREES).
PRESET_TREES: dict[str, str] = {"fine": "fine"}

#: The preset used when neither ``--preset`` nor a ``[train]`` table names one.
DEFAULT_PRESET = "default"


def describe(key: str) -> str:
    """``"default: odd, quick: odd, paper: none"``: a setting's value in each preset."""
    return ", ".join(f"{name}: {values.get(key, '-')}" for name, values in PRESETS.items())
