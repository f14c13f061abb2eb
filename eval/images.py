"""Image similarity of a rendered view against a photo, the paper's Eq. 16-18 (Sec. 3.4, Table 4.4.2).

- Images are compared scaled to [0, 1] (8-bit / 255, 16-bit / 65535): the paper's MSE values of 0.04-0.13 imply
  that scale, and so MAX = 1 in PSNR.
- Eq. 16, SSIM: Wang et al. 2004, Gaussian-weighted (scikit-image's `structural_similarity` with
  `gaussian_weights=True, sigma=1.5, use_sample_covariance=False`, data_range 1: an 11 x 11 window, K1 0.01,
  K2 0.03). Without a mask the score is scikit-image's own (the mean SSIM map, 5 border pixels cropped).
- Eq. 17, PSNR = 10 log10(1 / MSE) dB (infinite for identical images); Eq. 18, MSE = mean (I - K)^2.
- Grey (the headline numbers; ITU-R BT.709 luma, scikit-image's `rgb2gray`) and per channel (red, green, blue).
- A mask (non-zero = compare) ignores pixels where the render has no mesh: MSE and PSNR over the mask's pixels,
  SSIM the mean of the SSIM map over the pixels whose whole window lies inside the mask (the mask eroded by the
  window's radius; an all-ones mask gives the unmasked score exactly).
- Images of different sizes: the test image (and the mask) is resized to the truth's size, with a warning.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from limrsf.errors import EvalError, require_file

log = logging.getLogger("limrsf.eval")

SSIM_SIGMA = 1.5
SSIM_RADIUS = int(3.5 * SSIM_SIGMA + 0.5)  # scikit-image's Gaussian window radius (truncate 3.5): 5 px
CHANNELS = ("red", "green", "blue")


def read_image_01(path: str | Path, what: str = "image") -> np.ndarray:
    """An image file as float64 in [0, 1]: (H, W) grey or (H, W, 3) RGB (an alpha channel is dropped).
    EvalError naming the file when it is not an image or holds NaN."""
    from limrsf.session import PNG_SIGNATURE, png_damage

    p = require_file(path, what)
    data = p.read_bytes()
    why = png_damage(data) if data.startswith(PNG_SIGNATURE) else None
    if why is not None:
        raise EvalError(f"{why} ({what})", p)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if img is None:
        raise EvalError(f"not a readable image ({what})", p)
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB) if img.shape[2] >= 3 else img[..., 0]
    if np.issubdtype(img.dtype, np.integer):
        return img.astype(np.float64) / float(np.iinfo(img.dtype).max)
    out = img.astype(np.float64)
    if not np.isfinite(out).all():
        raise EvalError(f"{int((~np.isfinite(out)).sum())} pixel values are NaN or infinite ({what})", p)
    if out.min() < 0 or out.max() > 1:
        raise EvalError(f"a floating-point image must hold values in [0, 1], not {out.min():g}..{out.max():g} "
                        f"({what})", p)
    return out


def grey(img: np.ndarray) -> np.ndarray:
    """(H, W) luma of an RGB image in [0, 1] (BT.709, as scikit-image's rgb2gray); a grey image as it is."""
    from skimage.color import rgb2gray

    return img if img.ndim == 2 else rgb2gray(img)


@dataclass(frozen=True)
class Similarity:
    """Eq. 16-18 of one image pair (one channel or grey)."""

    ssim: float
    psnr: float  # dB; inf for identical images
    mse: float  # on [0, 1]

    def as_dict(self) -> dict[str, float | None]:
        """JSON values: an infinite PSNR (identical images) is null."""
        return {"ssim": self.ssim, "psnr": self.psnr if np.isfinite(self.psnr) else None, "mse": self.mse}


def ssim_map(a: np.ndarray, b: np.ndarray) -> tuple[float, np.ndarray]:
    """(mean SSIM as scikit-image gives it, the (H, W) SSIM map) of two 2-D images in [0, 1]."""
    from skimage.metrics import structural_similarity

    return structural_similarity(a, b, data_range=1.0, gaussian_weights=True, sigma=SSIM_SIGMA,
                                 use_sample_covariance=False, full=True)


def ssim_support(mask: np.ndarray) -> np.ndarray:
    """The pixels whose whole SSIM window lies inside `mask` (and inside the image: scikit-image's crop)."""
    k = 2 * SSIM_RADIUS + 1
    return cv2.erode(mask.astype(np.uint8), np.ones((k, k), np.uint8), borderType=cv2.BORDER_CONSTANT,
                     borderValue=0).astype(bool)


def similarity(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None,
               smap: np.ndarray | None = None) -> tuple[Similarity, np.ndarray]:
    """Eq. 16-18 of two 2-D images in [0, 1] of one size, over `mask` (H, W) bool when given; and the SSIM map
    (pass `smap`, the pair's SSIM map, to score several masks of one pair)."""
    if smap is None:
        mean_ssim, smap = ssim_map(a, b)
    elif mask is None:
        raise ValueError("a precomputed SSIM map needs a mask")
    diff2 = (a - b) ** 2
    if mask is None:
        mse = float(diff2.mean())
    else:
        mse = float(diff2[mask].mean())
        mean_ssim = float(smap[ssim_support(mask)].mean())
    psnr = float(10.0 * np.log10(1.0 / mse)) if mse > 0 else float("inf")
    return Similarity(float(mean_ssim), psnr, mse), smap


@dataclass
class ImageComparison:
    """Eq. 16-18 of a test image against a truth image: grey and per channel, and what was compared."""

    grey: Similarity
    channels: dict[str, Similarity]  # red, green, blue (empty for grey images)
    size: tuple[int, int]  # (width, height) compared
    compared_pixels: int
    ssim_map: np.ndarray  # (H, W) grey SSIM map
    truth: Path | None = None
    test: Path | None = None
    mask: Path | None = None
    warnings: list[str] = field(default_factory=list)

    def report(self) -> dict[str, Any]:
        """--json: `ssim`, `psnr`, `mse` (grey) first, then per channel and the details."""
        return {**self.grey.as_dict(), "channels": {k: v.as_dict() for k, v in self.channels.items()},
                "width": self.size[0], "height": self.size[1], "compared_pixels": self.compared_pixels,
                "truth": _str(self.truth), "test": _str(self.test), "mask": _str(self.mask),
                "warnings": self.warnings}

    def summary_lines(self) -> list[str]:
        w, h = self.size
        head = f"{self.test} against {self.truth}" if self.truth else "test image against truth image"
        lines = [f"{head}: {w} x {h}, {self.compared_pixels:,} pixels compared"
                 + (f" (mask {self.mask})" if self.mask else ""),
                 f"  grey   SSIM {self.grey.ssim:.4f}  PSNR {self.grey.psnr:.2f} dB  MSE {self.grey.mse:.4f}"]
        lines += [f"  {k:<6} SSIM {v.ssim:.4f}  PSNR {v.psnr:.2f} dB  MSE {v.mse:.4f}" for k, v in self.channels.items()]
        return lines


def _str(p: Path | None) -> str | None:
    return None if p is None else str(p)


def _resized(img: np.ndarray, size: tuple[int, int], nearest: bool = False) -> np.ndarray:
    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_AREA
    return cv2.resize(img, size, interpolation=interp)


def compare_images(truth: np.ndarray, test: np.ndarray, mask: np.ndarray | None = None,
                   names: tuple[Path | None, Path | None, Path | None] = (None, None, None)) -> ImageComparison:
    """Eq. 16-18 of `test` against `truth` (both (H, W) or (H, W, 3) in [0, 1]) over `mask` ((H, W), non-zero
    = compare). `names`: the files (truth, test, mask), for messages."""
    t_name, x_name, m_name = names
    channels = [1 if a.ndim == 2 else a.shape[2] for a in (truth, test)]
    if channels[0] != channels[1]:
        raise EvalError(f"the images have different channel counts: truth {channels[0]}, test {channels[1]} "
                        "(compare grey with grey, colour with colour)", x_name)
    for a, n in ((truth, t_name), (test, x_name)):
        if not np.isfinite(a).all():
            raise EvalError("the image holds NaN or infinite values", n)
    warnings = []
    size = (truth.shape[1], truth.shape[0])
    if test.shape[:2] != truth.shape[:2]:
        warnings.append(f"the test image is {test.shape[1]} x {test.shape[0]}, the truth {size[0]} x {size[1]}: "
                        "the test image was resized to the truth's size")
        test = np.clip(_resized(test, size), 0.0, 1.0)
    sel = None
    if mask is not None:
        m = np.asarray(mask)
        m = (m.max(axis=2) if m.ndim == 3 else m) > 0
        if m.shape != truth.shape[:2]:
            warnings.append(f"the mask is {m.shape[1]} x {m.shape[0]}: resized to {size[0]} x {size[1]}")
            m = _resized(m.astype(np.uint8), size, nearest=True) > 0
        if not ssim_support(m).any():
            raise EvalError(f"the mask leaves no pixel whose {2 * SSIM_RADIUS + 1} x {2 * SSIM_RADIUS + 1} SSIM "
                            "window lies inside it", m_name)
        sel = m
    if min(size) < 2 * SSIM_RADIUS + 1:
        raise EvalError(f"the images are {size[0]} x {size[1]}: SSIM needs at least {2 * SSIM_RADIUS + 1} pixels "
                        "on each side", t_name)
    g, smap = similarity(grey(truth), grey(test), sel)
    per = {} if truth.ndim == 2 else {c: similarity(truth[..., k], test[..., k], sel)[0]
                                      for k, c in enumerate(CHANNELS)}
    n = int(sel.sum()) if sel is not None else size[0] * size[1]
    return ImageComparison(g, per, size, n, smap, t_name, x_name, m_name, warnings)


def run_images(truth: str | Path, test: str | Path, mask: str | Path | None = None,
               json_path: str | Path | None = None, cfg=None) -> ImageComparison:
    """`limrsf eval images`: Eq. 16-18 of the image file `test` against `truth`, over `mask` when given; writes
    `json_path` (and its provenance) when given."""
    a = read_image_01(truth, "truth image")
    b = read_image_01(test, "test image")
    m = None if mask is None else read_image_01(mask, "mask")
    res = compare_images(a, b, m, (Path(truth), Path(test), None if mask is None else Path(mask)))
    for w in res.warnings:
        log.warning(w)
    if json_path:
        from limrsf.eval.blindspot_eval import write_json_with_provenance
        from limrsf.config import Config

        write_json_with_provenance(json_path, res.report(), cfg or Config(), [truth, test, mask], "eval images")
    return res
