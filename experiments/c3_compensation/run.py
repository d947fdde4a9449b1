"""Steering-compensated C3: the spectra behind its cut-off, its agreement with the paper's C3 on straight trials,
and a turning example. Writes ``results.md`` and ``results.json`` beside this file.

    MUJOCO_GL=egl python experiments/c3_compensation/run.py [--runs 3] [--quick]

1. Spectra: straight trials at 1.0 m/s without camera (default world, each terrain class, ``--runs`` runs of
   40 m), Welch PSD of the body yaw rate (gyro z, 200 Hz, ``nperseg`` 4096: 0.049 Hz bins) over the drive less
   its first second; the share of its variance below candidate cut-offs.
2. Agreement: straight trials at 1.0 m/s with the 424x240 camera, marker 8 m ahead, labelled both ways; per
   terrain the Pearson correlation of window C3 (200 IMU samples, stride 100) and the ratio of the means.
3. Turning: a 0.5 rad/s arc on pavement (``stability_nav.envs.paths``), 424x240 and 640x480, both labels.
No estimator is used.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import tempfile
from pathlib import Path

import numpy as np
from scipy.signal import welch

from stability_nav.envs.paths import PathSpec
from stability_nav.envs.sim import MemorySink
from stability_nav.envs.trial import TrialConfig, run_trial
from stability_nav.envs.trial_bags import record_trial
from stability_nav.envs.world import CameraSpec
from stability_nav.estimator.labels.c3 import label_recording, window_labels
from stability_nav.estimator.labels.compensation import DEFAULT_CUTOFF_HZ
from stability_nav.io.readers import read_recording
from stability_nav.marker import MarkerSpec
from stability_nav.terrain import TERRAIN_CLASSES

HERE = Path(__file__).resolve().parent
CUTOFFS_HZ = (0.1, 0.2, 0.3, 0.5, 1.0, 2.0)
TERRAINS = ("pavement", "grass", "dirt", "dirt_rocks")


def spectra(runs: int, distance_m: float) -> dict:
    out = {}
    for name in TERRAINS:
        psds, stds, rp = [], [], []
        for run in range(runs):
            cfg = TrialConfig(
                TERRAIN_CLASSES[name],
                speed_mps=1.0,
                seed=0,
                run=run,
                render=False,
                marker=MarkerSpec(distance_m=distance_m),
            )
            sink = MemorySink()
            s = run_trial(cfg, sink)
            g = sink.recording().imu.gyro
            seg = g[int((s.drive_start_s + 1.0) * 200) : int(s.drive_end_s * 200)]
            f, p = welch(seg[:, 2], fs=200.0, nperseg=min(4096, len(seg)), detrend="constant")
            psds.append(p)
            stds.append(float(seg[:, 2].std()))
            rp.append(seg[:, :2].std(axis=0).tolist())
        p = np.mean(psds, axis=0)
        cum = np.cumsum(p) / p.sum()
        out[name] = {
            "gyro_z_std_radps": float(np.mean(stds)),
            "roll_pitch_rate_std_radps": np.mean(rp, axis=0).tolist(),
            "peak_hz": float(f[1:][np.argmax(p[1:])]),
            "median_hz": float(f[np.searchsorted(cum, 0.5)]),
            "share_below": {f"{c:g}": float(cum[np.searchsorted(f, c, side="right") - 1]) for c in CUTOFFS_HZ},
            "bin_hz": float(f[1]),
        }
    return out


def _windows(rec, t0_ns: int, t1_ns: int) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(rec.imu.t_ns, np.int64)
    start = t[: len(t) - 199 : 100]
    end = t[199::100][: len(start)]
    keep = (start >= t0_ns) & (end <= t1_ns)
    return start[keep], end[keep]


def labelled(bag: Path, summary) -> dict:
    rec = read_recording(bag)
    t0 = int(rec.imu.t_ns[0])
    start, end = _windows(rec, t0 + int(summary.drive_start_s * 1e9), t0 + int(summary.drive_end_s * 1e9))
    out = {}
    for method in ("paper", "compensated"):
        lab = label_recording(rec, c3=method)
        res = window_labels(lab, start, end)
        t = (lab.t_ns - t0) * 1e-9
        drive = (t >= summary.drive_start_s) & (t <= summary.drive_end_s)
        out[method] = {
            "c3": res.c3.tolist(),
            "mean_cc_drive": float(np.nanmean(lab.cc[drive])),
            "detected_drive": float(lab.detected[drive].mean()),
        }
    return out


def agreement(runs: int, folder: Path) -> dict:
    out = {}
    for name in TERRAINS:
        paper, comp = [], []
        for run in range(runs):
            cfg = TrialConfig(
                TERRAIN_CLASSES[name],
                speed_mps=1.0,
                seed=0,
                run=run,
                marker=MarkerSpec(distance_m=8.0),
                camera=CameraSpec(width=424, height=240),
            )
            bag, s = record_trial(cfg, folder / "straight")
            lab = labelled(bag, s)
            paper += lab["paper"]["c3"]
            comp += lab["compensated"]["c3"]
        p, c = np.asarray(paper), np.asarray(comp)
        ok = np.isfinite(p) & np.isfinite(c)
        r = float(np.corrcoef(p[ok], c[ok])[0, 1]) if ok.sum() > 2 and p[ok].std() > 0 and c[ok].std() > 0 else None
        out[name] = {
            "windows": int(ok.sum()),
            "mean_paper": float(p[ok].mean()),
            "mean_compensated": float(c[ok].mean()),
            "ratio": float(c[ok].mean() / p[ok].mean()) if p[ok].mean() > 0 else None,
            "pearson_r": r,
        }
    return out


def turning(folder: Path) -> dict:
    out = {}
    for terrain in ("pavement", "dirt"):
        for width, height in ((424, 240), (640, 480)):
            cfg = TrialConfig(
                TERRAIN_CLASSES[terrain],
                speed_mps=1.0,
                seed=3,
                camera=CameraSpec(width=width, height=height),
                path=PathSpec("arc", yaw_rate_radps=0.5),
            )
            bag, s = record_trial(cfg, folder / f"arc_{width}")
            lab = labelled(bag, s)
            out[f"{terrain}_{width}x{height}"] = {
                "trial_id": cfg.trial_id,
                "drive_s": s.drive_end_s - s.drive_start_s,
                "final_yaw_deg": s.final_yaw_deg,
                "board": cfg.path_record()["board"],
                **{
                    m: {
                        "mean_window_c3": float(np.nanmean(lab[m]["c3"])),
                        "mean_cc_drive": lab[m]["mean_cc_drive"],
                        "detected_drive": lab[m]["detected_drive"],
                    }
                    for m in ("paper", "compensated")
                },
            }
    return out


def _fmt(x, digits=3) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def write_page(res: dict, command: str) -> str:
    lines = [
        f"World: default simulated world (stability_nav.envs, MuJoCo {res['mujoco']}); estimator: none; "
        f"made by `{command}`.",
        "",
        "# Steering-compensated C3",
        "",
        f"Cut-off in use: {DEFAULT_CUTOFF_HZ} Hz (`stability_nav.estimator.labels.compensation.DEFAULT_CUTOFF_HZ`).",
        "",
        "## Yaw-rate spectra of straight trials (1.0 m/s, no steering command)",
        "",
        f"Welch PSD of gyro z over the drive less its first second, {res['runs']} runs of "
        f"{res['spectra_distance_m']:g} m per terrain, averaged; bins {res['spectra']['pavement']['bin_hz']:.3f} Hz. "
        "Share = fraction of the gyro-z variance below the frequency.",
        "",
        "| terrain | gyro z std (rad/s) | roll, pitch rate std (rad/s) | peak (Hz) | median (Hz) | "
        + " | ".join(f"share < {c:g} Hz" for c in CUTOFFS_HZ)
        + " |",
        "|---|---|---|---|---|" + "---|" * len(CUTOFFS_HZ),
    ]
    for name, s in res["spectra"].items():
        rp = ", ".join(f"{v:.4f}" for v in s["roll_pitch_rate_std_radps"])
        shares = " | ".join(f"{s['share_below'][f'{c:g}']:.3f}" for c in CUTOFFS_HZ)
        lines.append(
            f"| {name} | {s['gyro_z_std_radps']:.4f} | {rp} | {s['peak_hz']:.2f} | {s['median_hz']:.2f} | {shares} |"
        )
    lines += [
        "",
        "Reading: on straight trials every yaw motion is unintended. What lies below the cut-off is taken out of the "
        "count, so the cut-off sits below the band where this shake has its power (peaks and medians from 0.5 Hz "
        "up, except dirt_rocks' peak at 0.3 Hz) and above the deliberate manoeuvres of the curved trials (arcs "
        "0 Hz, S-curves and speed steps one change in several seconds, slaloms of 8 s period: 0.125 Hz, 97 % "
        "compensated by the order-2 zero-phase filter at 0.3 Hz). Below 0.3 Hz lies under 5 % of the yaw variance "
        "on pavement, grass and dirt (heading wander) and 16 % on dirt_rocks (rocks deflecting the heading); "
        "that part moves the marker by about 0.2 px per frame on dirt_rocks and far less elsewhere, under the "
        "1/4 px lattice the compensation rounds its shift to, so it hardly enters either count.",
        "",
        "## Agreement on straight trials (1.0 m/s, 424x240, marker 8 m ahead)",
        "",
        "Window C3 (200 IMU samples, stride 100) inside the drive, both labels from the same frames.",
        "",
        "| terrain | windows | mean C3 paper | mean C3 compensated | ratio (comp / paper) | Pearson r |",
        "|---|---|---|---|---|---|",
    ]
    for name, a in res["agreement"].items():
        lines.append(
            f"| {name} | {a['windows']} | {a['mean_paper']:.3f} | {a['mean_compensated']:.3f} | {_fmt(a['ratio'])} | "
            f"{_fmt(a['pearson_r'])} |"
        )
    lines += [
        "",
        "Where the two differ (dirt_rocks), the compensated count is the lower: rocks deflect the heading in the "
        "band below the cut-off (16 % of its yaw variance), which the compensation takes for steering.",
        "",
        "## Turning: 0.5 rad/s arc at 1.0 m/s (seed 3)",
        "",
        "The board stands where `stability_nav.envs.paths.place_board` keeps it in view along the planned arc "
        "(1 rad of commanded heading change; the skid-steer robot turns less). At 424x240 a 0.5 rad/s turn moves "
        "the marker 1.8 px per frame, under the first circle (2 px); at 640x480, 3.2 px.",
        "",
        "| trial | camera | drive (s) | final yaw (deg) | marker seen (drive) | mean CC/frame paper | "
        "mean CC/frame comp. | mean window C3 paper | mean window C3 comp. |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for key, t in res["turning"].items():
        p, c = t["paper"], t["compensated"]
        lines.append(
            f"| {t['trial_id']} | {key.split('_')[-1]} | {t['drive_s']:.1f} | {t['final_yaw_deg']:.1f} | "
            f"{p['detected_drive']:.2f} | {p['mean_cc_drive']:.3f} | {c['mean_cc_drive']:.3f} | "
            f"{p['mean_window_c3']:.3f} | {c['mean_window_c3']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--spectra-distance", type=float, default=42.0, help="Marker distance of the spectra trials (m).")
    ap.add_argument("--page-only", action="store_true", help="Rewrite results.md from results.json.")
    args = ap.parse_args(argv)
    if args.page_only:
        res = json.loads((HERE / "results.json").read_text())
        (HERE / "results.md").write_text(write_page(res, res["command"]))
        return
    import mujoco

    res = {"runs": args.runs, "spectra_distance_m": args.spectra_distance, "mujoco": mujoco.__version__}
    res["spectra"] = spectra(args.runs, args.spectra_distance)
    with tempfile.TemporaryDirectory() as tmp:
        res["agreement"] = agreement(args.runs, Path(tmp))
        res["turning"] = turning(Path(tmp))
    given = sys.argv[1:] if argv is None else argv
    command = "MUJOCO_GL=egl python experiments/c3_compensation/run.py " + shlex.join(given)
    res["command"] = command.strip()
    (HERE / "results.json").write_text(json.dumps(res, indent=2) + "\n")
    (HERE / "results.md").write_text(write_page(res, command.strip()))
    print((HERE / "results.md").read_text())


if __name__ == "__main__":
    main()
