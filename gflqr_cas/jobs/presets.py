"""The training presets, as plain data in one place.

Kept free of heavy imports so that ``gflqr-cas train --help`` can state each
preset's real values without loading the numerics; :mod:`gflqr_cas.jobs.train`
turns an entry into :class:`~gflqr_cas.training.GASettings`.
"""

from __future__ import annotations

#: Preset name to the GASettings fields it sets (the others keep their defaults).
PRESETS: dict[str, dict[str, int | str | bool]] = {
    # The default run (docs/design.md, "Training search: what bought what"): the
    # paper's island size on the odd-symmetric genome, scored on one case per mirror
    # class (0.47 of the CPU time of 88 cases), and a coordinate-descent polish of the
    # run's best when the GA crawls (not fed back into the islands). 300 generations:
    # the measured seed-0 run of 700 had 0.9033 from generation 250 and ended at 0.9022
    # (docs/design.md), so the last 400 generations bought 0.001 for 57 % of the time.
    "default": {
        "pop_size": 112,
        "islands": 4,
        "generations": 300,
        "symmetry": "odd",
        "mirror_cases": True,
        "local_every": 5,
    },
    # The embedded quick run: 12 to 13 CPU-minutes of GA on 2 cores (the
    # baseline for the paper's arm ships with the package), and below 1 (better than
    # per-case optimal static LQR on average). It searches mirror-symmetric trees:
    # with few generations the full 222-gene search is a lottery (1.08 and 0.91 after
    # 250 generations for seeds 0 and 1), the 116-gene odd-symmetric one less so; 250
    # generations still gave 0.90, 0.91 and 0.997, hence 800 (see docs/design.md).
    "quick": {"pop_size": 24, "islands": 4, "generations": 800, "symmetry": "odd"},
    # The paper's run: 112 chromosomes, 4 populations, 1,500 generations, full tree.
    "paper": {"pop_size": 112, "islands": 4, "generations": 1500, "symmetry": "none"},
}

#: Presets that train another tree than the paper's (gflqr_cas.fuzzy.TREES).
PRESET_TREES: dict[str, str] = {}

#: The preset used when neither ``--preset`` nor a ``[train]`` table names one.
DEFAULT_PRESET = "default"


def describe(key: str) -> str:
    """``"default: odd, quick: odd, paper: none"``: a setting's value in each preset."""
    return ", ".join(f"{name}: {values.get(key, '-')}" for name, values in PRESETS.items())
