"""Analysis of an mrcal solve, run by the interpreter that has mrcal (Debian's /usr/bin/python3 + python3-mrcal).

Not imported by limrsf (the venv has no mrcal): `limrsf.calib.intrinsics_mrcal` runs

    /usr/bin/python3 calib/mrcal_helper.py MODEL.cameramodel [--unproject PIXELS.json]

and reads one JSON object from stdout:

- `mrcal_version`, `lensmodel`, `intrinsics`, `imagersize`, `calobject_warp`
- `frames`: per board observation, `imagepath`, `residuals` (object_height_n x object_width_n x 2, observed minus
  projected, null where not observed) and `weight` (mrcal's: < 0 for a point missing in corners.vnl or rejected
  as an outlier by the solve)
- `observed_pixel_uncertainty`: what mrcal.projection_uncertainty infers from the residuals (std of the
  chessboard residuals at the optimum)
- `intrinsics_std`: 1-sigma of every intrinsic, propagated exactly as mrcal.projection_uncertainty propagates
  (Var(b) = s^2 inv(J*'J*) J*obs' J*obs inv(J*'J*), in the packed state, unpacked); null if that fails
- `projection_uncertainty_px`: worst-direction 1-sigma at infinity at the image centre and the four corners
- with `--unproject PIXELS.json` (a list of [x, y]): `unprojected`, their unit rays, to fit an OpenCV model to a
  splined one where the splined one is constrained (the observed corners)
"""

from __future__ import annotations

import json
import sys


def _jsonable(a):
    import numpy as np

    a = np.asarray(a, dtype=float)
    return [None if not np.isfinite(v) else float(v) for v in a.ravel()] if a.ndim == 1 else \
        [_jsonable(x) for x in a]


def analyse(path: str, unproject: str | None = None) -> dict:
    import numpy as np
    import mrcal

    model = mrcal.cameramodel(path)
    lensmodel, intrinsics = model.intrinsics()
    W, H = (int(v) for v in model.imagersize())
    oi = model.optimization_inputs()
    out: dict = {"mrcal_version": getattr(mrcal, "__version__", "2.x"), "lensmodel": lensmodel,
                 "intrinsics": [float(v) for v in intrinsics], "imagersize": [W, H]}
    if oi is None:
        out["error"] = "the model has no optimization_inputs"
        return out
    obs = oi["observations_board"]  # (Nobs, Hn, Wn, 3): x, y, weight
    idx = oi["indices_frame_camintrinsics_camextrinsics"]
    frames = oi["frames_rt_toref"]
    warp = oi.get("calobject_warp")
    Hn, Wn = obs.shape[1:3]
    ref = mrcal.ref_calibration_object(Wn, Hn, oi["calibration_object_spacing"], calobject_warp=warp)
    paths = oi.get("imagepaths")
    out["calobject_warp"] = None if warp is None else [float(v) for v in warp]
    frame_list = []
    for k in range(len(obs)):
        iframe, icam, iext = (int(v) for v in idx[k])
        p = mrcal.transform_point_rt(frames[iframe], ref)
        if iext >= 0:
            p = mrcal.transform_point_rt(oi["extrinsics_rt_fromref"][iext], p)
        q = mrcal.project(p, oi["lensmodel"], oi["intrinsics"][icam])
        r = obs[k, ..., :2] - q
        seen = (obs[k, ..., 0] >= 0) & (obs[k, ..., 1] >= 0)
        r[~seen] = np.nan
        frame_list.append({"imagepath": None if paths is None else str(paths[k]),
                           "residuals": _jsonable(r.reshape(-1, 2)), "weight": _jsonable(obs[k, ..., 2].ravel())})
    out["frames"] = frame_list

    bpacked, x, Jpacked, factorization = mrcal.optimizer_callback(**oi)
    sigma = float(np.std(mrcal.residuals_chessboard(oi, residuals=x).ravel()))
    out["observed_pixel_uncertainty"] = sigma
    try:
        from mrcal.model_analysis import _propagate_calibration_uncertainty

        Nstate = Jpacked.shape[-1]
        i0 = mrcal.state_index_intrinsics(0, **oi)
        n_i = len(intrinsics)
        D = np.ones(Nstate)
        mrcal.unpack_state(D, **oi)  # in place: b = D b*
        dF = np.zeros((n_i, Nstate))
        dF[np.arange(n_i), i0 + np.arange(n_i)] = D[i0 : i0 + n_i]
        nobs = mrcal.num_measurements_boards(**oi)
        if nobs == mrcal.num_measurements(**oi):
            nobs = None
        cov = _propagate_calibration_uncertainty(dF, factorization, Jpacked, nobs, sigma, "covariance")
        out["intrinsics_std"] = [float(v) for v in np.sqrt(np.clip(np.diag(cov), 0, None))]
    except Exception as exc:  # a private helper: report, do not fail
        out["intrinsics_std"] = None
        out["intrinsics_std_error"] = f"{type(exc).__name__}: {exc}"

    names = {"centre": ((W - 1) / 2.0, (H - 1) / 2.0), "top_left": (0.0, 0.0), "top_right": (W - 1.0, 0.0),
             "bottom_left": (0.0, H - 1.0), "bottom_right": (W - 1.0, H - 1.0)}
    q = np.array(list(names.values()))
    v = mrcal.unproject(q, lensmodel, intrinsics, normalize=True)
    try:
        unc = mrcal.projection_uncertainty(v, model=model, atinfinity=True, what="worstdirection-stdev")
        out["projection_uncertainty_px"] = {k: float(u) for k, u in zip(names, unc)}
    except Exception as exc:
        out["projection_uncertainty_px"] = None
        out["projection_uncertainty_error"] = f"{type(exc).__name__}: {exc}"

    if unproject is not None:
        with open(unproject) as f:
            gq = np.asarray(json.load(f), dtype=float).reshape(-1, 2)
        out["unprojected"] = _jsonable(mrcal.unproject(gq, lensmodel, intrinsics, normalize=True))
    return out


def main(argv: list[str]) -> int:
    if not argv:
        sys.stderr.write(__doc__)
        return 2
    pts = None
    if "--unproject" in argv:
        k = argv.index("--unproject")
        pts = argv[k + 1]
        argv = argv[:k] + argv[k + 2 :]
    json.dump(analyse(argv[0], pts), sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
