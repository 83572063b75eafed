"""Human-readable episode summaries shared by the core runner and the graph command."""

from __future__ import annotations

from collections.abc import Mapping

__all__ = ["SUMMARY_FIELDS", "format_summary"]

#: (key, label, format) of the summary lines, in order
SUMMARY_FIELDS = (
    ("episodes", "episodes", "{:.0f}"),
    ("tracking_time_s", "tracking time T_track [s]", "{:.3f}"),
    ("lost_fraction", "episodes lost", "{:.0%}"),
    ("error_xy_nm", "E_xy [nm]", "{:.1f}"),
    ("error_xyz_nm", "E_xyz [nm]", "{:.1f}"),
    ("mae_x_nm", "MAE x [nm]", "{:.1f}"),
    ("mae_y_nm", "MAE y [nm]", "{:.1f}"),
    ("mae_z_nm", "MAE z [nm]", "{:.1f}"),
    ("mean_counts_per_scan", "counts per scan C", "{:.2f}"),
    ("count_rate_kcps", "count rate [kcps]", "{:.1f}"),
    ("loop_delay_scans", "loop delay m [scans]", "{:.0f}"),
    ("deadline_misses", "deadline misses", "{:.0f}"),
    ("max_lateness_us", "latest command [us late]", "{:.0f}"),
    # not measured: eq. (9) of the configuration, the free particle's first-passage time
    ("tau_s", "tau = R^2/(6D), model [s]", "{:.3f}"),
)


def format_summary(summary: Mapping[str, float], title: str = "episode summary") -> str:
    """Aligned ``label: value`` lines for the keys of :data:`SUMMARY_FIELDS` present."""
    lines = [title]
    for key, label, fmt in SUMMARY_FIELDS:
        if key in summary:
            lines.append(f"  {label:<28} {fmt.format(summary[key])}")
    return "\n".join(lines)
