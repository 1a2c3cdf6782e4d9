"""Step 1 of the diagnosis: where and when does the model fail?

:func:`locate` takes a recording and a model's predicted markers and splits the
residual ``measured - predicted`` into components that separate effects:

* a **world direction**: the mean residual vector and the share of the residual
  energy along the principal axis (gravity and tip loads are world-fixed);
* the **bending-plane frame** of each marker: radial (toward the bend), tangential
  (out of the bending plane) and axial (along the backbone);
* **arc station**: RMS per marker and per section, base to tip;
* **loading vs unloading** (the change of the total tension since the previous
  sample), **total tension**, **horizontal reach** of the predicted tip, **time**;
* the residual at the **lowest tensions** (what is there with the arm "at rest").

It returns a plain dictionary (the JSON ``location`` block) with the numbers and a
list of sentences that say it in words.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..model import kinematics as kin
from ..model.params import ArmParams
from ..recordings import Recording


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman rank correlation (NaN-safe); 0 when either side is constant."""
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 4:
        return 0.0
    ra = np.argsort(np.argsort(a[ok])).astype(float)
    rb = np.argsort(np.argsort(b[ok])).astype(float)
    if ra.std() == 0 or rb.std() == 0:
        return 0.0
    return float(np.corrcoef(ra, rb)[0, 1])


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x ** 2))) if x.size else math.nan


def bending_frames(arm: ArmParams, tensions: np.ndarray, marker_stations: np.ndarray
                   ) -> np.ndarray:
    """(T, K, 3, 3) unit vectors radial, tangential, axial at each marker of the
    nominal constant-curvature shape (rows of the last-but-one axis)."""
    plain = arm.replace(effects={})
    ms = np.asarray(marker_stations, dtype=float)
    fractions = np.unique(ms[:, 1])
    bb = kin.backbone(plain, tensions, stations=fractions)
    cp = kin.curve_parameters(plain, tensions)
    idx = [1 + (int(s) - 1) * fractions.size + int(np.searchsorted(fractions, f)) for s, f in ms]
    R = bb.rotation[:, idx]  # (T, K, 3, 3)
    theta = cp.plane_angle[:, ms[:, 0].astype(int) - 1]  # (T, K)
    c, s = np.cos(theta), np.sin(theta)
    z = np.zeros_like(c)
    local = np.stack([np.stack([c, s, z], -1), np.stack([-s, c, z], -1),
                      np.stack([z, z, z - 1.0], -1)], axis=-2)  # (T, K, 3, 3)
    return np.einsum("tkab,tkcb->tkca", R, local)


def hysteresis(rec: Recording) -> tuple[float, int]:
    """Model-free loading/unloading gap: RMS distance (m) between the markers measured
    at the same tensions reached while loading and while unloading, and the number
    of such tension sets.  The direction of a sample is the sign of the change of the
    total tension since the last different tension set (holds keep it)."""
    total = rec.tensions.sum(axis=1)
    direction = np.zeros(rec.n_samples)
    last = 0.0
    for k in range(1, rec.n_samples):
        change = total[k] - total[k - 1]
        if abs(change) > 1e-9:
            last = np.sign(change)
        direction[k] = last
    keys = [tuple(np.round(t, 6)) for t in rec.tensions]
    groups: dict[tuple, dict[float, list[int]]] = {}
    for k, key in enumerate(keys):
        if direction[k] != 0:
            groups.setdefault(key, {}).setdefault(direction[k], []).append(k)
    gaps = []
    for by_dir in groups.values():
        if 1.0 in by_dir and -1.0 in by_dir:
            up = np.nanmean(rec.markers[by_dir[1.0]], axis=0)
            down = np.nanmean(rec.markers[by_dir[-1.0]], axis=0)
            d = np.sum((up - down) ** 2, axis=1)
            gaps.extend(d[np.isfinite(d)])
    if not gaps:
        return math.nan, 0
    return float(np.sqrt(np.mean(gaps))), len(gaps)


def locate(recording: Recording, arm: ArmParams, predicted: np.ndarray,
           noise_floor_m: float | None = None) -> dict[str, Any]:
    """Summary of the residual ``recording.markers - predicted`` (see the module doc)."""
    rec = recording
    res = rec.markers - predicted  # (T, K, 3)
    seen = np.all(np.isfinite(res), axis=2)
    e2 = np.where(seen, np.sum(np.where(np.isfinite(res), res, 0.0) ** 2, axis=2), np.nan)
    total = float(np.sqrt(np.nanmean(e2))) if seen.any() else math.nan
    names = rec.marker_names
    per_marker = {n: float(np.sqrt(np.nanmean(e2[:, k]))) if seen[:, k].any() else math.nan
                  for k, n in enumerate(names)}
    per_section: dict[str, float] = {}
    for sec in sorted({int(s) for s in rec.marker_stations[:, 0]}):
        cols = rec.marker_stations[:, 0] == sec
        vals = e2[:, cols]
        per_section[str(sec)] = float(np.sqrt(np.nanmean(vals))) if np.isfinite(vals).any() \
            else math.nan
    flat = res[seen]  # (P, 3)
    mean_vec = flat.mean(axis=0) if flat.size else np.zeros(3)
    if flat.shape[0] >= 3:
        _, sv, vt = np.linalg.svd(flat, full_matrices=False)
        axis = vt[0] * np.sign(vt[0] @ mean_vec or 1.0)
        axis_share = float(sv[0] ** 2 / np.sum(sv ** 2))
    else:
        axis, axis_share = np.array([0.0, 0.0, 1.0]), math.nan
    mean_share = float(np.sum(mean_vec ** 2) / max(np.mean(np.sum(flat ** 2, axis=1)), 1e-30)) \
        if flat.size else math.nan
    # bending-plane components
    frames = bending_frames(arm, np.maximum(rec.tensions, 0.0), rec.marker_stations)
    comp = np.einsum("tkca,tka->tkc", frames, np.where(np.isfinite(res), res, 0.0))
    comp = np.where(seen[..., None], comp, np.nan)
    comp_rms = {k: _rms(comp[..., i]) for i, k in enumerate(("radial", "tangential", "axial"))}
    energy = sum(v ** 2 for v in comp_rms.values() if math.isfinite(v)) or 1.0
    comp_share = {k: (v ** 2 / energy if math.isfinite(v) else math.nan)
                  for k, v in comp_rms.items()}
    # dependence on the state of the arm
    mag = np.sqrt(np.nanmean(e2, axis=1))  # (T,) per-sample RMS over markers
    total_tension = rec.tensions.sum(axis=1)
    dt = np.diff(total_tension, prepend=total_tension[0])
    loading, unloading = dt > 1e-6, dt < -1e-6
    radial_mean = np.nanmean(comp[..., 0], axis=1)
    plain = arm.replace(effects={})
    tip = kin.forward_kinematics(plain, np.maximum(rec.tensions, 0.0)).position
    reach = np.hypot(tip[:, 0], tip[:, 1])
    low = total_tension <= np.quantile(total_tension, 0.1) + 1e-9
    gap, n_gap = hysteresis(rec)
    out: dict[str, Any] = {
        "rms_m": total,
        "per_marker_rms_m": per_marker,
        "per_section_rms_m": per_section,
        "world": {"mean_vector_m": mean_vec.tolist(), "mean_share": mean_share,
                  "principal_axis": axis.tolist(), "principal_share": axis_share},
        "bending_plane_rms_m": comp_rms,
        "bending_plane_share": comp_share,
        "loading_radial_mean_m": float(np.nanmean(radial_mean[loading])) if loading.any()
        else math.nan,
        "unloading_radial_mean_m": float(np.nanmean(radial_mean[unloading])) if unloading.any()
        else math.nan,
        "hysteresis_m": gap,
        "hysteresis_pairs": n_gap,
        "correlation": {"total_tension": _corr(total_tension, mag),
                        "horizontal_reach": _corr(reach, mag),
                        "time": _corr(rec.time, mag)},
        "low_tension_rms_m": float(np.sqrt(np.nanmean(mag[low] ** 2))) if low.any() else math.nan,
        "worst_marker": max(per_marker, key=lambda k: per_marker[k]
                            if math.isfinite(per_marker[k]) else -1.0) if per_marker else None,
        "noise_floor_m": noise_floor_m,
    }
    out["sentences"] = describe(out)
    return out


def describe(loc: dict[str, Any]) -> list[str]:
    """The location summary in words, with the numbers."""
    mm = 1e3
    s: list[str] = []
    s.append(f"The model misses the markers by {loc['rms_m'] * mm:.2f} mm RMS; per section "
             + ", ".join(f"{k}: {v * mm:.2f} mm" for k, v in loc["per_section_rms_m"].items())
             + f"; worst at marker {loc['worst_marker']}.")
    floor = loc.get("noise_floor_m")
    if floor:
        ratio = loc["rms_m"] / floor
        s.append(f"That is {ratio:.1f} times the measurement noise floor ({floor * mm:.2f} mm)"
                 + ("; the residual is consistent with noise alone." if ratio < 1.25 else "."))
    w = loc["world"]
    if math.isfinite(w["mean_share"]) and w["mean_share"] > 0.3:
        v = np.asarray(w["mean_vector_m"])
        d = v / (np.linalg.norm(v) or 1.0)
        s.append(f"{100 * w['mean_share']:.0f} % of the residual energy is a common world "
                 f"offset along ({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}) "
                 f"({np.linalg.norm(v) * mm:.2f} mm): a world-fixed load (weight, payload).")
    elif math.isfinite(w["principal_share"]) and w["principal_share"] > 0.6:
        a = w["principal_axis"]
        s.append(f"{100 * w['principal_share']:.0f} % of the residual lies along one world axis "
                 f"({a[0]:+.2f}, {a[1]:+.2f}, {a[2]:+.2f}).")
    share = loc["bending_plane_share"]
    dom = max(share, key=lambda k: share[k] if math.isfinite(share[k]) else -1)
    s.append("In each section's bending-plane frame the residual is "
             + ", ".join(f"{k} {100 * v:.0f} %" for k, v in share.items())
             + f" (energy): mostly {dom}.")
    gap = loc["hysteresis_m"]
    noise = floor or 0.0
    if math.isfinite(gap) and gap > 2.0 * noise * math.sqrt(2.0 / 3.0) and gap > 0.2 * loc["rms_m"]:
        s.append(f"The same tensions reached while loading and while unloading give markers "
                 f"{gap * mm:.2f} mm apart (RMS over {loc['hysteresis_pairs']} markers): a "
                 "loading/unloading hysteresis (friction, backlash).")
    c = loc["correlation"]
    for key, label in (("total_tension", "total tension"),
                       ("horizontal_reach", "horizontal reach of the tip"), ("time", "time")):
        if abs(c[key]) > 0.5:
            s.append(f"The error {'grows' if c[key] > 0 else 'shrinks'} with the {label} "
                     f"(rank correlation {c[key]:+.2f}).")
    if math.isfinite(loc["low_tension_rms_m"]) and loc["low_tension_rms_m"] > 0.5 * loc["rms_m"]:
        s.append(f"It is present at the lowest tensions too ({loc['low_tension_rms_m'] * mm:.2f}"
                 " mm RMS): something bends the arm that no tendon commands.")
    return s
