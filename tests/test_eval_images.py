"""Eq. 16-18 (limrsf.eval.images): SSIM against an independent Gaussian SSIM, PSNR and MSE by hand, grey and per
channel, masks, resizing, and the image files that cannot be compared."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from limrsf.errors import EvalError
from limrsf.eval.images import compare_images, read_image_01, run_images


def textured(h: int = 96, w: int = 128, seed: int = 0) -> np.ndarray:
    """A smooth RGB image in [0, 1] with structure at several scales."""
    rng = np.random.default_rng(seed)
    img = np.stack([gaussian_filter(rng.random((h, w)), s) for s in (1.0, 2.0, 4.0)], axis=2)
    img -= img.min(axis=(0, 1))
    return img / img.max(axis=(0, 1))


def wang_ssim(a: np.ndarray, b: np.ndarray) -> float:
    """Wang et al. 2004 written out: Gaussian window sigma 1.5 (11 taps), population (co)variances, C1 = (0.01 L)^2,
    C2 = (0.03 L)^2 with L = 1, mean over the image less 5 border pixels."""
    f = lambda x: gaussian_filter(x, 1.5, truncate=3.5, mode="reflect")
    ma, mb = f(a), f(b)
    va, vb, cov = f(a * a) - ma * ma, f(b * b) - mb * mb, f(a * b) - ma * mb
    c1, c2 = 0.01**2, 0.03**2
    s = (2 * ma * mb + c1) * (2 * cov + c2) / ((ma * ma + mb * mb + c1) * (va + vb + c2))
    return float(s[5:-5, 5:-5].mean())


def test_ssim_is_wang_2004_gaussian():
    a = textured()[..., 0]
    b = np.clip(a + np.random.default_rng(1).normal(0, 0.05, a.shape), 0, 1)
    res = compare_images(a, b)
    assert res.grey.ssim == pytest.approx(wang_ssim(a, b), abs=1e-9)
    assert 0.3 < res.grey.ssim < 0.95  # a real difference, not a degenerate score


def test_psnr_and_mse_by_hand_on_the_unit_scale():
    a = np.zeros((32, 32))
    res = compare_images(a, a + 0.1)
    assert res.grey.mse == pytest.approx(0.01)
    assert res.grey.psnr == pytest.approx(20.0)
    # Constant images: only the luminance term, (C1) / (0.1^2 + C1).
    assert res.grey.ssim == pytest.approx(1e-4 / (0.01 + 1e-4))
    same = compare_images(a + 0.5, a + 0.5)
    assert (same.grey.ssim, same.grey.mse, same.grey.psnr) == (1.0, 0.0, float("inf"))
    assert same.report()["psnr"] is None


def test_grey_and_each_channel():
    a = textured()
    b = a.copy()
    b[..., 0] = np.clip(b[..., 0] + 0.2, 0, 1)  # only red differs
    res = compare_images(a, b)
    assert res.channels["green"].mse == 0 and res.channels["blue"].mse == 0
    assert res.channels["red"].mse == pytest.approx(np.mean((a[..., 0] - b[..., 0]) ** 2))
    luma = lambda x: x @ np.array([0.2125, 0.7154, 0.0721])  # BT.709
    assert res.grey.mse == pytest.approx(np.mean((luma(a) - luma(b)) ** 2))
    assert res.grey.ssim == pytest.approx(wang_ssim(luma(a), luma(b)), abs=1e-9)


def test_mask_ignores_pixels_without_mesh():
    a = textured()
    b = a.copy()
    b[:, 80:] = 0.0  # the render has no mesh on the right
    mask = np.zeros(a.shape[:2], bool)
    mask[:, :80] = True
    res = compare_images(a, b, mask)
    assert res.grey.ssim == pytest.approx(1.0) and res.grey.mse == 0.0
    assert res.compared_pixels == 80 * a.shape[0]
    assert compare_images(a, b).grey.ssim < 0.8
    full = compare_images(a, b, np.ones(a.shape[:2]))  # an all-ones mask: the unmasked score exactly
    assert full.grey.ssim == pytest.approx(compare_images(a, b).grey.ssim, abs=1e-12)


def test_different_sizes_are_resized_with_a_warning():
    a = textured(96, 128)
    small = cv2.resize(a, (64, 48), interpolation=cv2.INTER_AREA)
    res = compare_images(a, small)
    assert res.size == (128, 96) and "resized to the truth's size" in res.warnings[0]
    assert res.grey.ssim > 0.8


def test_files_on_the_unit_scale_and_json(tmp_path):
    a = textured()
    u8 = np.rint(a * 255).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "a8.png"), u8[..., ::-1])
    cv2.imwrite(str(tmp_path / "a16.png"), (u8.astype(np.uint16) * 257)[..., ::-1])  # 257 = 65535 / 255
    assert np.allclose(read_image_01(tmp_path / "a8.png"), u8 / 255.0)
    assert np.allclose(read_image_01(tmp_path / "a16.png"), u8 / 255.0)
    b = np.clip(u8.astype(int) + 20, 0, 255).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "b.png"), b[..., ::-1])
    res = run_images(tmp_path / "a8.png", tmp_path / "b.png", json_path=tmp_path / "s.json")
    want = compare_images(u8 / 255.0, b / 255.0)
    assert res.grey == want.grey
    data = json.loads((tmp_path / "s.json").read_text())
    assert (data["ssim"], data["psnr"], data["mse"]) == (want.grey.ssim, want.grey.psnr, want.grey.mse)
    assert set(data["channels"]) == {"red", "green", "blue"}


def test_images_that_cannot_be_compared(tmp_path):
    (tmp_path / "text.png").write_text("not an image\n")
    with pytest.raises(EvalError, match=r"text.png: not a readable image \(truth image\)"):
        run_images(tmp_path / "text.png", tmp_path / "text.png")
    a = np.rint(textured() * 255).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "rgb.png"), a)
    cv2.imwrite(str(tmp_path / "grey.png"), a[..., 0])
    with pytest.raises(EvalError, match=r"grey.png: the images have different channel counts: truth 3, test 1"):
        run_images(tmp_path / "rgb.png", tmp_path / "grey.png")
    nan = textured()[..., 0].astype(np.float32)
    nan[3, 4] = np.nan
    cv2.imwrite(str(tmp_path / "nan.tiff"), nan)
    with pytest.raises(EvalError, match=r"nan.tiff: 1 pixel values are NaN"):
        run_images(tmp_path / "grey.png", tmp_path / "nan.tiff")
    cv2.imwrite(str(tmp_path / "empty_mask.png"), np.zeros(a.shape[:2], np.uint8))
    with pytest.raises(EvalError, match="the mask leaves no pixel"):
        run_images(tmp_path / "rgb.png", tmp_path / "rgb.png", tmp_path / "empty_mask.png")
