"""Colour-index images with coarser levels, so a zoomed-out map keeps its walls.

Drawing a 2001 x 2001 grid in an 800-pixel window samples every second or
third cell: a wall one cell thick vanishes at some zoom levels and flickers
while panning. The map view therefore draws, when zoomed out, a level of the
image where 2**k x 2**k cells are pooled into one pixel by a rule that keeps
what matters on a map:

- ``"occupancy"``: if any cell of the block leans occupied (colour index
  above the unknown index), the most occupied one; otherwise the most free
  one (so observed free space is not eaten by its unknown surroundings);
- ``"max"``: the largest index (observation counts: the most observed cell).

Levels are built on demand and then kept current region by region, so the
changed-region path stays cheap at every zoom. Pure numpy, no Qt.
"""

from __future__ import annotations

import numpy as np

#: Colour index of unknown cells in the probability map (round(255 * 0.5)).
UNKNOWN_INDEX = 128

POOL_RULES = ("occupancy", "max")


def pool2(index: np.ndarray, rule: str = "occupancy") -> np.ndarray:
    """Pool 2 x 2 blocks of a colour-index image.

    Parameters
    ----------
    index : (h, w) ndarray of uint8
    rule : {"occupancy", "max"}

    Returns
    -------
    (ceil(h / 2), ceil(w / 2)) ndarray of uint8
        A partial block at the bottom or right edge pools its real cells only.

    >>> a = np.array([[10, 128], [128, 128]], np.uint8)
    >>> int(pool2(a)[0, 0]), int(pool2(a, "max")[0, 0])
    (10, 128)
    >>> int(pool2(np.array([[10, 200], [128, 5]], np.uint8))[0, 0])
    200
    """
    if rule not in POOL_RULES:
        raise ValueError(f"unknown pooling rule {rule!r}; choose one of {', '.join(POOL_RULES)}")
    h, w = index.shape
    h2, w2 = (h + 1) // 2, (w + 1) // 2
    if (2 * h2, 2 * w2) != (h, w):
        # repeating the edge is neutral for both max and min
        index = np.pad(index, ((0, 2 * h2 - h), (0, 2 * w2 - w)), mode="edge")
    # pairwise element-wise steps: much faster than a reduction over a
    # (h2, 2, w2, 2) view
    rows_mx = np.maximum(index[0::2], index[1::2])
    mx = np.maximum(rows_mx[:, 0::2], rows_mx[:, 1::2])
    if rule == "max":
        return mx
    rows_mn = np.minimum(index[0::2], index[1::2])
    mn = np.minimum(rows_mn[:, 0::2], rows_mn[:, 1::2])
    return np.where(mx > UNKNOWN_INDEX, mx, mn)


class PooledImage:
    """A (H, W) colour-index image, its pooled levels, and their packed colours.

    Parameters
    ----------
    index : (H, W) ndarray of uint8
        Taken over (not copied) when C-contiguous uint8.
    lut_packed : (256,) ndarray of uint32
        Packed RGBA colour of each index.
    rule : {"occupancy", "max"}
        How blocks are pooled, see :func:`pool2`.
    packed : (H, W) ndarray of uint32, optional
        ``lut_packed[index]`` when the caller has it already.

    Notes
    -----
    Level k has shape (ceil(H / 2**k), ceil(W / 2**k)); level 0 is the image.
    The packed arrays of built levels are updated in place, so an image item
    that wraps one sees the change after a repaint.
    """

    def __init__(self, index: np.ndarray, lut_packed: np.ndarray, rule: str = "occupancy",
                 packed: np.ndarray | None = None):
        if rule not in POOL_RULES:
            raise ValueError(f"unknown pooling rule {rule!r}; choose one of {', '.join(POOL_RULES)}")
        self.lut = lut_packed
        self.rule = rule
        idx = np.ascontiguousarray(index, dtype=np.uint8)
        self._index = [idx]
        self._packed = [np.ascontiguousarray(packed if packed is not None else lut_packed[idx],
                                             dtype=np.uint32)]

    @property
    def shape(self) -> tuple[int, int]:
        return self._index[0].shape

    @property
    def index(self) -> np.ndarray:
        """Level 0 colour indices (H, W), uint8; read it, do not write it."""
        return self._index[0]

    def max_level(self) -> int:
        """The coarsest useful level: the one whose larger side is 1 or 2 pixels."""
        n = max(self.shape)
        k = 0
        while n > 2:
            n = (n + 1) // 2
            k += 1
        return k

    def packed(self, level: int = 0) -> np.ndarray:
        """Packed colours of a level, (ceil(H / 2**k), ceil(W / 2**k)) uint32."""
        level = max(0, min(int(level), self.max_level()))
        while len(self._index) <= level:
            idx = pool2(self._index[-1], self.rule)
            self._index.append(idx)
            self._packed.append(self.lut[idx])
        return self._packed[level]

    def set_region(self, region, index_block: np.ndarray) -> None:
        """Write level-0 indices of a region and bring every built level up to date.

        Parameters
        ----------
        region : (row0, row1, col0, col1)
            Half-open, level-0 indices.
        index_block : (row1 - row0, col1 - col0) ndarray of uint8
        """
        r0, r1, c0, c1 = region
        block = np.asarray(index_block, dtype=np.uint8)
        self._index[0][r0:r1, c0:c1] = block
        self._packed[0][r0:r1, c0:c1] = self.lut[block]
        self._propagate(region)

    def embed(self, shape, offset, regions, index_of) -> "PooledImage":
        """This image inside a larger one (a grown grid), reusing what it can.

        Parameters
        ----------
        shape : (H, W)
            Of the new image.
        offset : (d_row, d_col)
            Where this image's (0, 0) lands; it must fit inside ``shape``.
        regions : list of (row0, row1, col0, col1)
            New-image regions to colour afresh: at least every cell outside
            this image, plus whatever changed inside it.
        index_of : callable (row0, row1, col0, col1) -> ndarray of uint8
            Level-0 indices of a new-image region.

        Returns
        -------
        PooledImage
            Built levels are carried over while the offset keeps their blocks
            aligned (a multiple of 2**k), and brought up to date.
        """
        d_row, d_col = offset
        h, w = shape
        ph, pw = self.shape
        idx = np.empty((h, w), dtype=np.uint8)
        packed = np.empty((h, w), dtype=np.uint32)
        idx[d_row:d_row + ph, d_col:d_col + pw] = self._index[0]
        packed[d_row:d_row + ph, d_col:d_col + pw] = self._packed[0]
        for r0, r1, c0, c1 in regions:
            block = np.asarray(index_of(r0, r1, c0, c1), dtype=np.uint8)
            idx[r0:r1, c0:c1] = block
            packed[r0:r1, c0:c1] = self.lut[block]
        new = PooledImage(idx, self.lut, self.rule, packed=packed)
        for k in range(1, len(self._index)):
            f = 2 ** k
            if d_row % f or d_col % f:
                break  # blocks no longer line up: coarser levels are rebuilt on demand
            old_i, old_p = self._index[k], self._packed[k]
            oi, oj = d_row // f, d_col // f
            ik = np.zeros((-(-h // f), -(-w // f)), dtype=np.uint8)
            pk = np.zeros(ik.shape, dtype=np.uint32)
            ik[oi:oi + old_i.shape[0], oj:oj + old_i.shape[1]] = old_i
            pk[oi:oi + old_i.shape[0], oj:oj + old_i.shape[1]] = old_p
            new._index.append(ik)
            new._packed.append(pk)
        for region in regions:
            new._propagate(region)
        return new

    def _propagate(self, region) -> None:
        """Recompute the built levels above a level-0 region."""
        r0, r1, c0, c1 = region
        for k in range(1, len(self._index)):
            fine = self._index[k - 1]
            r0, r1, c0, c1 = r0 // 2, (r1 + 1) // 2, c0 // 2, (c1 + 1) // 2
            pooled = pool2(fine[2 * r0:2 * r1, 2 * c0:2 * c1], self.rule)
            self._index[k][r0:r1, c0:c1] = pooled
            self._packed[k][r0:r1, c0:c1] = self.lut[pooled]
