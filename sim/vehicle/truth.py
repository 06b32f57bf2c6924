"""The plant's truth CSV: the vessel's state, the wrench applied and the true current."""

from __future__ import annotations

import csv
import math
import time
from typing import IO

from sim.plant import Plant, PlantState

from .clock import time_boot_ms

Vec3 = tuple[float, float, float]

TRUTH_COLUMNS = ("t_ms", "t", "x", "y", "psi", "u_r", "v_r", "r", "tau_u", "tau_v", "tau_r",
                 "vc_n", "vc_e")  # the true current v_c(t) [m/s]


class TruthWriter:
    """The truth CSV (:data:`TRUTH_COLUMNS`), floats at full precision, flushed ≥ 1/s."""

    FLUSH_EVERY_S = 1.0

    def __init__(self, path: str, plant: Plant | None = None):
        self._plant = plant
        self._file: IO[str] = open(path, "w", newline="", encoding="utf-8")
        self._csv = csv.writer(self._file)
        self._csv.writerow(TRUTH_COLUMNS)
        self._flushed = time.monotonic()
        self._dirty = True

    def row(self, t_s: float, x: PlantState, tau: Vec3) -> None:
        # csv writes floats with repr: full precision
        vc = self._plant.current_at(t_s) if self._plant is not None else (math.nan, math.nan)
        self._csv.writerow([time_boot_ms(t_s), t_s, *x, *tau, *vc])
        self._dirty = True
        self.flush_if_due()

    def flush_if_due(self) -> None:
        """Flush rows written more than FLUSH_EVERY_S ago (also called while waiting)."""
        now = time.monotonic()
        if self._dirty and now - self._flushed >= self.FLUSH_EVERY_S:
            self._file.flush()
            self._flushed, self._dirty = now, False

    def close(self) -> None:
        self._file.close()
