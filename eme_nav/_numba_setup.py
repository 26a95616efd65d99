"""Prefer OpenMP for numba's parallel loops: the TBB probe on machines with an old TBB only warns."""

import numba

numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]
