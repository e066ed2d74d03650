"""The FFT masked NCC engine: a template and its mask against every placement over an overhead image
(Padfield 2012), for many templates against one image.

With the template normalised inside mask ``M`` (``sum M T = 0``), ``NCC(t) = (S * MT)(t) / sqrt(((S^2 * M)(t)
- (S * M)(t)^2 / n) sum M T^2)``, ``*`` a correlation, taken by FFT (``ducc0``) at the next fast size. An
image's spectra are kept per quarter turn: headings 90 deg apart share one template and its spectra,
correlated exactly with the image turned the other way.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field

import ducc0.fft as dfft
import numpy as np


@dataclass(frozen=True)
class Fourier:
    """``rfft2`` of each channel of an image ``(C, H, W)`` at the next fast size, for circular correlation."""

    spectra: np.ndarray  # (C, rows, cols // 2 + 1)
    shape: tuple[int, int]

    @classmethod
    def of(cls, image: np.ndarray) -> Fourier:
        shape = (dfft.good_size(image.shape[1], True), dfft.good_size(image.shape[2], True))
        padded = np.zeros((len(image), *shape), np.float32)
        padded[:, : image.shape[1], : image.shape[2]] = image
        return cls(dfft.r2c(padded, axes=(1, 2)), shape)

    def kernel_spectra(self, kernels: np.ndarray) -> np.ndarray:
        """The spectra of ``kernels`` ``(N, k, k)`` turned by 180 deg, for correlation by a product with
        ``spectra``. The first pass runs over the kernels' rows only."""
        rows, cols = self.shape
        count, size = len(kernels), kernels.shape[-1]
        flipped = np.zeros((count, size, cols), np.float32)
        flipped[..., :size] = kernels[..., ::-1, ::-1]
        f_kernels = np.zeros((count, rows, cols // 2 + 1), np.complex64)
        f_kernels[:, :size] = dfft.r2c(flipped, axes=(2,))
        return dfft.c2c(f_kernels, axes=(1,), out=f_kernels)

    def inverse(self, products: np.ndarray, start: int, out_shape: tuple[int, int]) -> np.ndarray:
        """The correlations of the spectra ``products`` ``(N, rows, cols // 2 + 1)`` (overwritten): the
        outputs from ``start`` on along each axis, ``out_shape`` of them. The last pass runs over the
        output rows only."""
        dfft.c2c(products, axes=(1,), forward=False, inorm=2, out=products)
        columns = products[:, start : start + out_shape[0]]
        return dfft.c2r(columns, axes=(2,), lastsize=self.shape[1], forward=False, inorm=2)[
            ..., start : start + out_shape[1]
        ]


@dataclass
class Template:
    """A template ``(C, k, k)`` and its mask ready to correlate: each channel zero-mean and of unit energy
    under the mask, stacked with the mask (``kernels``, ``(C + 1, k, k)``); their spectra per FFT shape
    as correlations ask for them."""

    kernels: np.ndarray
    n: float  # cells under the mask
    _spectra: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)

    @classmethod
    def of(cls, template: np.ndarray, mask: np.ndarray) -> Template | None:
        """None when the mask holds under 50 cells or a channel is flat under it: no NCC to take."""
        n = float(np.count_nonzero(mask))
        if n < 50:
            return None
        m = mask.astype(np.float32)
        mean = (template * m).sum(axis=(1, 2), keepdims=True) / n
        t = (template - mean) * m
        energy = np.square(t, dtype=np.float64).sum(axis=(1, 2), keepdims=True)
        if not np.all(energy > 0):
            return None
        kernels = np.empty((len(template) + 1, *m.shape), np.float32)
        kernels[:-1] = t / np.sqrt(energy)
        kernels[-1] = m
        return cls(kernels, n)

    def spectra(self, fourier: Fourier) -> np.ndarray:
        if fourier.shape not in self._spectra:
            self._spectra[fourier.shape] = fourier.kernel_spectra(self.kernels)
        return self._spectra[fourier.shape]


@dataclass(frozen=True)
class Spectra:
    """An overhead feature image ``(C, H, W)`` with ``pad`` cells (the template radius) of context around
    it (reflected past a raster's edges). The FFTs of its channels and their squares are taken when
    first correlated with (of a raster at full resolution, only crops are: ``_refine``).
    Circular correlation of the next fast size wraps only the outputs of templates reaching past the
    padded image's end onto those reaching past its start: neither is kept (``ncc``), so no room for
    the template is added."""

    image: np.ndarray  # padded, (C, H + 2 pad, W + 2 pad)
    pad: int
    _turned: dict[int, Spectra] = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def of(cls, image: np.ndarray, pad: int) -> Spectra:
        return cls.of_padded(np.pad(image, ((0, 0), (pad, pad), (pad, pad)), mode="symmetric"), pad)

    @classmethod
    def of_padded(cls, padded: np.ndarray, pad: int) -> Spectra:
        """From an image that carries ``pad`` cells of context on each side already (a crop of a padded one)."""
        g = np.array(padded, np.float32)
        g -= g.mean(axis=(1, 2), keepdims=True)  # NCC ignores an offset; float32 sums of squares keep their digits
        return cls(g, pad)

    @functools.cached_property
    def fourier(self) -> Fourier:
        """Of the channels, then of their squares (for the local sums under a mask)."""
        return Fourier.of(np.concatenate([self.image, np.square(self.image)]))

    def turned(self, quarter_turns: int) -> Spectra:
        """The image turned counterclockwise by ``quarter_turns`` x 90 deg (as ``np.rot90``), with its own
        spectra, kept: the coarse satellite's are held four times."""
        q = quarter_turns % 4
        if q == 0:
            return self
        if q not in self._turned:
            image = np.ascontiguousarray(np.rot90(self.image, q, axes=(1, 2)))
            self._turned[q] = Spectra(image, self.pad)
        return self._turned[q]

    def ncc(self, template: Template | None, quarter_turns: int = 0) -> np.ndarray:
        """Masked NCC, the mean over the channels, with the template (its channels as this image's) turned
        clockwise by ``quarter_turns`` x 90 deg centred on every pixel of the unpadded image ``(H, W)``; -1
        everywhere for no template (``Template.of``). A turned template is correlated exactly, on the
        image turned the other way, with the spectra of the template as it is: headings 90 deg apart
        share them, a quarter of the coarse sweep's kernel transforms."""
        h, w = self.image.shape[1] - 2 * self.pad, self.image.shape[2] - 2 * self.pad
        if template is None:
            return np.full((h, w), -1.0)
        if quarter_turns % 4:
            return np.rot90(self.turned(quarter_turns).ncc(template), -quarter_turns)
        channels, fourier = len(self.image), self.fourier
        f_kernels = template.spectra(fourier)
        start = template.kernels.shape[1] - 1  # the output whose template is centred on the first unpadded pixel
        st = fourier.inverse(fourier.spectra[:channels] * f_kernels[:channels], start, (h, w))  # S * MT
        sm, var = np.split(fourier.inverse(fourier.spectra * f_kernels[channels:], start, (h, w)), 2)  # S * M, S^2 * M
        np.square(sm, out=sm)
        sm /= template.n
        var -= sm
        st /= np.sqrt(np.maximum(var, 1e-3 * template.n, out=var), out=var)
        return st.sum(axis=0) / channels  # as st.mean(axis=0), to the bit, in half the time


def quarter_turns(headings: Sequence[float]) -> list[tuple[float, list[tuple[int, int]]]]:
    """Headings grouped by their template: ``(base heading, [(index, quarter turns clockwise from the
    base)])``, a group for each heading modulo 90 deg that more than one share, else the heading alone."""
    groups: dict[float, list[tuple[int, float]]] = {}
    for i, heading in enumerate(headings):
        groups.setdefault(round(float(heading) % 90.0, 6), []).append((i, float(heading)))
    out = []
    for base, members in groups.items():
        if len(members) == 1:
            out.append((members[0][1], [(members[0][0], 0)]))
        else:
            out.append((base, [(i, round((heading - base) / 90.0) % 4) for i, heading in members]))
    return out
