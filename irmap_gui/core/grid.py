"""The global occupancy grid: log-odds and observation counts in a world frame.

Frame (the paper's, see ``docs/mapping.md``): cell (row i, column j) has its
centre at ``x = x0_cm + j * cell_cm``, ``y = y0_cm - i * cell_cm``; row 0 is on
top (largest y), columns grow with x. The default grid is 351 x 351 cells of
5 cm with cell (0, 0) centred on the world origin, so it spans
-2.5..1752.5 cm in x and -1752.5..2.5 cm in y, and the paper's start pose
(330, -330) cm is the centre of cell (66, 66).

A grid that grows keeps its own offset (``x0_cm``, ``y0_cm``): nothing outside
this class may assume where cell (0, 0) lies.
"""

from __future__ import annotations

import math

import numpy as np

#: Cells added at a time when a grid grows (in each direction that needs it).
GROW_BLOCK = 64


class OccupancyGrid:
    """Log-odds occupancy grid with per-cell observation counts.

    Parameters
    ----------
    shape : (int, int)
        (rows, columns).
    cell_cm : float
        Cell side (cm).
    x0_cm, y0_cm : float
        World position (cm) of the centre of cell (0, 0).

    Attributes
    ----------
    log_odds : (H, W) ndarray of float64
        ``log(p / (1 - p))`` per cell; 0 = unknown (p = 0.5).
    counts : (H, W) ndarray of uint32
        Number of beams that updated each cell.
    """

    def __init__(self, shape=(351, 351), cell_cm: float = 5.0,
                 x0_cm: float = 0.0, y0_cm: float = 0.0):
        rows, cols = (int(v) for v in shape)
        if rows < 1 or cols < 1:
            raise ValueError(f"grid shape must be positive, got {shape!r}")
        cell_cm = float(cell_cm)
        if not (math.isfinite(cell_cm) and cell_cm > 0.0):
            raise ValueError(f"grid cell_cm must be a positive size, got {cell_cm!r}")
        for name, v in (("x0_cm", x0_cm), ("y0_cm", y0_cm)):
            if not math.isfinite(float(v)):
                raise ValueError(f"grid {name} must be finite, got {v!r}")
        self.cell_cm = cell_cm
        self.x0_cm = float(x0_cm)
        self.y0_cm = float(y0_cm)
        self.log_odds = np.zeros((rows, cols), dtype=np.float64)
        self.counts = np.zeros((rows, cols), dtype=np.uint32)

    # -- frame -------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns)."""
        return self.log_odds.shape

    @property
    def extent_cm(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the cells' outer edges (cm)."""
        h, w = self.shape
        c = self.cell_cm
        return (self.x0_cm - c / 2, self.x0_cm + (w - 0.5) * c,
                self.y0_cm - (h - 0.5) * c, self.y0_cm + c / 2)

    def world_to_cell(self, x_cm, y_cm):
        """(row, col) of the cell containing a world point; may lie outside.

        Parameters
        ----------
        x_cm, y_cm : float or ndarray
            World coordinates (cm).

        Returns
        -------
        row, col : int or ndarray of int64

        >>> OccupancyGrid().world_to_cell(330.0, -330.0)
        (66, 66)
        """
        col = np.floor((np.asarray(x_cm, dtype=float) - self.x0_cm) / self.cell_cm + 0.5)
        row = np.floor((self.y0_cm - np.asarray(y_cm, dtype=float)) / self.cell_cm + 0.5)
        if col.ndim == 0:
            return int(row), int(col)
        return row.astype(np.int64), col.astype(np.int64)

    def cell_to_world(self, row, col):
        """World position (x_cm, y_cm) of the centre of cell (row, col)."""
        x = self.x0_cm + np.asarray(col, dtype=float) * self.cell_cm
        y = self.y0_cm - np.asarray(row, dtype=float) * self.cell_cm
        if x.ndim == 0:
            return float(x), float(y)
        return x, y

    def contains(self, row0: int, row1: int, col0: int, col1: int) -> bool:
        """True if the half-open block of cells lies inside the grid."""
        h, w = self.shape
        return 0 <= row0 and row1 <= h and 0 <= col0 and col1 <= w

    # -- values --------------------------------------------------------------
    def probability(self) -> np.ndarray:
        """(H, W) p(occupied) = 1 / (1 + exp(-log_odds)), a new array."""
        return 1.0 / (1.0 + np.exp(-self.log_odds))

    def region(self, row0: int, row1: int, col0: int, col1: int):
        """Copies of a half-open block: ``(log_odds, counts)``, each (h, w).

        Indices are clipped to the grid.
        """
        h, w = self.shape
        r0, r1 = max(0, row0), min(h, row1)
        c0, c1 = max(0, col0), min(w, col1)
        return (self.log_odds[r0:r1, c0:c1].copy(), self.counts[r0:r1, c0:c1].copy())

    def clear(self) -> None:
        """Every cell back to unknown (log-odds 0, count 0); the frame is kept."""
        self.log_odds.fill(0.0)
        self.counts.fill(0)

    def copy(self) -> "OccupancyGrid":
        g = OccupancyGrid.__new__(OccupancyGrid)
        g.cell_cm = self.cell_cm
        g.x0_cm = self.x0_cm
        g.y0_cm = self.y0_cm
        g.log_odds = self.log_odds.copy()
        g.counts = self.counts.copy()
        return g

    # -- growth --------------------------------------------------------------
    def grow_to_include(self, row0: int, row1: int, col0: int, col1: int,
                        block: int = GROW_BLOCK, max_cells: int | None = None) -> tuple[int, int]:
        """Grow the grid by whole blocks so that a half-open cell block fits.

        Every cell keeps its value and its world position: the offset
        (``x0_cm``, ``y0_cm``) moves with the new rows and columns added above
        and to the left.

        Parameters
        ----------
        row0, row1, col0, col1 : int
            The block, in current indices (may be negative or past the end).
        block : int
            Growth step (cells).
        max_cells : int, optional
            Largest allowed rows or columns; a growth beyond raises ValueError
            and leaves the grid unchanged.

        Returns
        -------
        (d_row, d_col) : (int, int)
            Rows and columns added before the old row 0 and column 0; an old
            index ``(i, j)`` is now ``(i + d_row, j + d_col)``.
        """
        h, w = self.shape
        block = int(block)
        if block < 1:
            raise ValueError(f"grow block must be >= 1, got {block}")

        def need(lo_missing, hi_missing):
            a = -(-max(0, lo_missing) // block) * block
            b = -(-max(0, hi_missing) // block) * block
            return a, b

        top, bottom = need(-row0, row1 - h)
        left, right = need(-col0, col1 - w)
        if not (top or bottom or left or right):
            return 0, 0
        nh, nw = h + top + bottom, w + left + right
        if max_cells is not None and max(nh, nw) > max_cells:
            raise ValueError(
                f"the map would grow to {nh} x {nw} cells, past the limit of {max_cells} "
                f"per side (MapperSettings.max_size_cm)")
        lo = np.zeros((nh, nw), dtype=np.float64)
        co = np.zeros((nh, nw), dtype=np.uint32)
        lo[top:top + h, left:left + w] = self.log_odds
        co[top:top + h, left:left + w] = self.counts
        self.log_odds = lo
        self.counts = co
        self.x0_cm -= left * self.cell_cm
        self.y0_cm += top * self.cell_cm
        return top, left
