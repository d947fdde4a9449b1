"""Progress bars around the library's long runs, for the command line and the demo."""

from __future__ import annotations

from pathlib import Path


def run_grid(grid, out: Path, *, overwrite: bool, jobs: int, cluster: str | None = None, resume: bool = False) -> list:
    """:func:`~stability_nav.envs.trial_bags.simulate_grid` with a progress bar (one tick per trial); ``cluster``: Ray.

    ``resume``: keep the bags recorded from the grid's own trials (they count as done), record the rest."""
    from tqdm import tqdm

    from stability_nav.envs.trial_bags import recorded_summary, simulate_grid

    trials = grid.trials()
    done = sum(recorded_summary(t, out) is not None for t in trials) if resume else 0
    with tqdm(total=len(trials), initial=done, desc="trials", unit="trial") as bar:

        def tick(summary) -> None:
            bar.set_postfix_str(f"{summary.trial_id} {summary.distance_m:.1f} m {summary.n_frames} frames")
            bar.update(1)

        return simulate_grid(grid, out, overwrite=overwrite, resume=resume, jobs=jobs, progress=tick, cluster=cluster)


def format_summary(results) -> str:
    """A plain-text table of recorded trials."""
    rows = ["trial                     drive_s  dist_m  v_mean  lat_m  yaw_deg    imu   gps  frames  bag_MB"]
    for path, s in results:
        size = sum(f.stat().st_size for f in Path(path).iterdir()) / 1e6
        rows.append(
            f"{s.trial_id:<25} {s.drive_end_s - s.drive_start_s:7.1f} {s.distance_m:7.2f} "
            f"{s.mean_drive_speed_mps:7.2f} {s.final_lateral_offset_m:6.2f} {s.final_yaw_deg:8.2f} "
            f"{s.n_imu:6d} {s.n_gps:5d} {s.n_frames:7d} {size:7.1f}"
        )
    return "\n".join(rows)


__all__ = ["format_summary", "run_grid"]
