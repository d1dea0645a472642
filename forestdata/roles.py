"""Data roles: which simulated data a knob may be chosen on, and which give the verdicts.

A simulated data set is a site and a seed (``forestdata simulate --site S --seed N``: trajectory
``i`` draws from ``SeedSequence([N, crc32(S), i])``, so two seeds give independent drives in the
same world). Two roles:

- **development**: every seed below 1000. Every knob of the presets (``docs/presets.md``) and of
  the conversion profile was chosen on seeds in this range: maple-grove seed 0 (the ``study``
  preset's fold-0 probes and 8-fold runs; the first paper-scale reproduction), maple-grove seed
  40 (``model.command_residual`` and ``expert_belief``, 4 x 2 min), the other forest
  sites and terrain-transitions at seed 0, and the benchmarks' bags (seeds 1, 3-6, 11, 21). The
  range is wider than these on purpose: a seed a session tried without writing it down is < 1000.
- **test**: ``TEST_SEEDS``, chosen on 2026-12-24 before any run on them. No knob is chosen on
  them; ``docs/results.md``'s verdicts come from them only. A seed is spent once per study:
  ``TEST_USE`` says which reproduction scale and study holds it, ``SPENT`` which ones a scale
  held before a preset changed.

``forestdata reproduce`` names the role of each study's data (``role_of``); the tests check that
every seed a scale simulates is declared here and that a verdict's data are test data.
"""

from __future__ import annotations

from forestdata.errors import InputError

#: Seeds a knob was (or may have been) chosen on.
DEVELOPMENT_SEEDS: range = range(0, 1000)

#: Seeds kept for verdicts: never tuned on. Those in ``TEST_USE`` and ``SPENT`` are spent; the
#: others are kept for later test runs (a paper-faithful preset, a repeat).
TEST_SEEDS: tuple[int, ...] = tuple(range(1000, 1010))

#: Which reproduction scale and study simulates its evaluated site at which test seed.
TEST_USE: dict[tuple[str, str], int] = {
    ("evidence", "forest"): 1006,  # maple-grove 4 x 2 min
    ("evidence", "simulation"): 1007,  # terrain-transitions 4 x 2 min
    ("paper", "forest"): 1002,  # maple-grove 8 x 7.5 min
    ("paper", "simulation"): 1003,  # terrain-transitions 6 x 4 min
}

#: Test seeds a scale used before and no longer does: a preset or the dataset's inputs changed
#: after their verdicts, so the next verdicts went to fresh seeds; their results are
#: docs/results-evidence-1.md (1000, 1001) and docs/results-evidence-2.md (1004, 1005). Never
#: reused.
SPENT: dict[int, str] = {
    1000: "`evidence` scale, forest study, before `model.command_residual`",
    1001: "`evidence` scale, simulation study, before `model.command_residual`",
    1004: "`evidence` scale, forest study, with the smoothed velocity labels as inputs",
    1005: "`evidence` scale, simulation study, with the smoothed velocity labels as inputs",
}

#: The seed of the sites a study trains on beside its evaluated site (development data: they
#: only ever enter training, never a verdict).
TRAINING_SITES_SEED = 0


def role_of(seed: int) -> str:
    """``"development"`` or ``"test"``; an ``InputError`` for a seed in neither role."""
    if seed in DEVELOPMENT_SEEDS:
        return "development"
    if seed in TEST_SEEDS:
        return "test"
    raise InputError(
        f"seed {seed} has no data role: declare it in forestdata/roles.py (development: "
        f"{DEVELOPMENT_SEEDS.start}-{DEVELOPMENT_SEEDS.stop - 1}, test: {list(TEST_SEEDS)})"
    )
