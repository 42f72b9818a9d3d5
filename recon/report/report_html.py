"""report.html: one standalone page (plots embedded as base64 PNG, no network access)."""

from __future__ import annotations

import base64
import html

import numpy as np

from recon.analysis import Analysis
from recon.reconstruction import Reconstruction
from recon.report import plots
from recon.report.pixel_errors import pixel_errors_px

_STYLE = """
body { font-family: sans-serif; margin: 2em; max-width: 1200px; color: #222; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
td, th { border: 1px solid #bbb; padding: 3px 8px; text-align: right; }
td.text { text-align: left; }
th { background: #eee; }
img { max-width: 100%; }
.note { color: #666; font-size: 0.9em; }
.warn { background: #fff3cd; border: 1px solid #e0b84c; padding: 0.5em 1em; }
"""


def _img(png: bytes, alt: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _num(value: float, fmt: str = "{:.2f}") -> str:
    return fmt.format(value) if value is not None and np.isfinite(value) else "-"


def _pm(value: float, sigma: float) -> str:
    if not np.isfinite(value):
        return "-"
    return f"{value:+.2f} &plusmn; {sigma:.2f}" if np.isfinite(sigma) else f"{value:+.2f}"


def _table(header: list[str], rows: list[list[str]], text_columns: set[int] = frozenset()) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join(
        "<tr>"
        + "".join(
            f'<td class="text">{c}</td>' if i in text_columns else f"<td>{c}</td>"
            for i, c in enumerate(row)
        )
        + "</tr>"
        for row in rows
    )
    return f"<table><tr>{head}</tr>{body}</table>"


def worst_facets(analysis: Analysis, count: int) -> list[tuple[int, int]]:
    """Give the (row, col) of the facets with the largest focus deviation, worst first."""
    focus = np.abs(analysis.focus_deviation_mm).reshape(-1)
    order = np.argsort(np.where(np.isfinite(focus), -focus, np.inf), kind="stable")
    n_cols = analysis.design.n_cols
    return [divmod(int(f), n_cols) for f in order[:count] if np.isfinite(focus[f])]


def _facet_rows(analysis: Analysis, facets: list[tuple[int, int]]) -> list[list[str]]:
    a = analysis
    rows = []
    for r, c in facets:
        f = r * a.design.n_cols + c
        rows.append(
            [
                str(r),
                str(c),
                str(int(a.corners_reconstructed[r, c])),
                _pm(a.canting_mrad[r, c, 0], a.canting_sigma_mrad[r, c, 0]),
                _pm(a.canting_mrad[r, c, 1], a.canting_sigma_mrad[r, c, 1]),
                _pm(a.focus_deviation_mm[r, c], a.focus_deviation_sigma_mm[r, c]),
                _num(a.intercept_factor[r, c], "{:.4f}"),
                _num(a.shape_residual_mm[r, c]),
                html.escape(a.corrections[f]),
                html.escape(a.reasons[f]),
            ]
        )
    return rows


_FACET_HEADER = [
    "row",
    "col",
    "corners",
    "canting x (mrad)",
    "canting y (mrad)",
    "focus dev. (mm)",
    "intercept",
    "shape resid. (mm)",
    "suggested correction",
    "not measured",
]


def report_html(
    reconstruction: Reconstruction, analysis: Analysis, truth: dict | None = None,
    sharpness: dict | None = None,
) -> str:  # fmt: skip
    """Give report.html's text: summary, heat maps, worst facets, residuals, corners per image;
    ``sharpness``, report.json's section of that name (recon.image_sharpness), adds its line
    and its warning."""
    a = analysis
    m = a.module
    design = a.design
    summary = [
        ["images (used)", f"{len(reconstruction.image_names)} ({_used(reconstruction)})"],
        [
            "corners reconstructed",
            f"{reconstruction.n_corners_reconstructed} of {4 * design.n_facets}",
        ],
        ["reprojection RMS (px)", _num(reconstruction.reprojection_rms_px, "{:.3f}")],
        ["narrow gaps read by their centre", _gaps_line(reconstruction.stats.get("gaps"))],
        ["weakly linked parts", _weak_links_line(reconstruction.stats.get("weak_links"))],
        ["facet gaps against the blur", _sharpness_line(sharpness)],
        ["canting RMS, |x, y| (mrad)", _num(m.canting_rms_mrad)],
        ["SDx from chord slopes (mrad)", _num(m.sdx_chord_mrad)],
        [
            "best-fit focal length (m)",
            f"{_num(m.best_fit_focal_length_m, '{:.4f}')} &plusmn; "
            f"{_num(m.best_fit_focal_length_sigma_m, '{:.4f}')} (design {design.focal_length_m})",
        ],
        ["torsion (mrad/m)", _pm(m.torsion_mrad_per_m, m.torsion_sigma_mrad_per_m)],
        [
            "intercept factor (ideal)",
            f"{_num(m.intercept_factor, '{:.4f}')} ({_num(m.intercept_factor_ideal, '{:.4f}')})",
        ],
    ]
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>troughscan report: {html.escape(design.name)}</title>",
        f"<style>{_STYLE}</style></head><body>",
        f"<h1>troughscan report: {html.escape(design.name)}</h1>",
        *_sharpness_message(sharpness),
        _table(["", ""], summary, {0}),
        "<p class='note'>Intercept: Monte Carlo with the "
        f"{html.escape(a.config.sun)} sun and {a.config.slope_error_mrad:g} mrad slope error, "
        f"receiver {1000 * design.absorber_diameter_m:.0f} mm on the design focal line.</p>",
        "<h2>Facet grid</h2>",
        "<p class='note'>Rows across the aperture from -x (row 0 at the bottom), columns along "
        "+y (column 0 on the left). Canting +y lowers the facet's +x edge; focus deviation "
        "is positive towards +x.</p>",
        _img(plots.heatmaps_png(a), "facet-grid heat maps"),
        "<h2>Worst facets (by focus deviation)</h2>",
        _table(_FACET_HEADER, _facet_rows(a, worst_facets(a, a.config.worst_facets)), {8, 9}),
        "<h2>Reprojection residuals</h2>",
        _img(
            plots.histogram_png(
                np.linalg.norm(reconstruction.residuals_px[reconstruction.inlier], axis=1)
                if len(reconstruction.residuals_px)
                else np.zeros(0),
                "reprojection residual of kept observations",
                "px",
            ),
            "reprojection residual histogram",
        ),
        "<h2>Corners per image</h2>",
        _img(_corners_per_image(reconstruction), "corners per image"),
    ]
    errors = pixel_errors_px(reconstruction.observations, truth)
    if errors is not None:
        parts += [
            "<h2>Pixel error against reference points</h2>",
            f"<p class='note'>{len(errors)} observations with a reference point.</p>",
            _img(plots.histogram_png(errors, "observed minus reference", "px"), "pixel errors"),
        ]
    if reconstruction.skipped_images:
        parts += [
            "<h2>Skipped images</h2>",
            _table(
                ["image", "reason"],
                [
                    [html.escape(str(s.get("image"))), html.escape(str(s.get("reason")))]
                    for s in reconstruction.skipped_images
                ],
                {0, 1},
            ),
        ]
    parts += _blurred_images(sharpness)
    all_facets = [(r, c) for r in range(design.n_rows) for c in range(design.n_cols)]
    parts += [
        "<h2>All facets</h2>",
        _table(_FACET_HEADER, _facet_rows(a, all_facets), {8, 9}),
        "</body></html>",
    ]
    return "\n".join(parts) + "\n"


def _sharpness_message(sharpness: dict | None) -> list[str]:
    """Give the paragraph of recon.image_sharpness's warning, or of its note, if any."""
    if sharpness and sharpness.get("warning"):
        return [f"<p class='warn'>Warning: {html.escape(sharpness['warning'])}.</p>"]
    if sharpness and sharpness.get("note"):
        return [f"<p class='note'>Note: {html.escape(sharpness['note'])}.</p>"]
    return []


def _blurred_images(sharpness: dict | None) -> list[str]:
    """Give the table of the images whose gaps were too narrow for their blur (the ones to
    take again), from recon.image_sharpness's section; none when there are none."""
    rows = [i for i in (sharpness or {}).get("images", []) if i.get("unresolved")]
    if not rows:
        return []
    table = [
        [
            html.escape(str(i["image"])),
            f"{i['blur_px']:.2f}",
            f"{i['narrow_gap_px']:.1f}",
            f"{i['gap_to_blur']:.2f}",
            str(i["corners"]),
        ]
        for i in sorted(rows, key=lambda i: i["gap_to_blur"])
    ]
    return [
        "<h2>Images too blurred for their gaps</h2>",
        "<p class='note'>The gaps beside their corners are less than"
        f" {sharpness['unresolved_below']:g} times their blur: their facets' offsets are read"
        " short.</p>",
        _table(["image", "blur (px, 1 sigma)", "gap (px)", "gap / blur", "corners"], table, {0}),
    ]


def _sharpness_line(sharpness: dict | None) -> str:
    """Say how wide the gaps were against the blur, from recon.image_sharpness's section."""
    if not sharpness:
        return "not measured"
    return (
        f"{sharpness['gap_to_blur']:.1f} times the blur (median gap"
        f" {sharpness['narrow_gap_px']:.1f} px, blur {sharpness['blur_px']:.2f} px, 1 sigma);"
        f" {sharpness['images_unresolved']} of {len(sharpness['images'])} images below"
        f" {sharpness['unresolved_below']:g}"
    )


def _gaps_line(gaps: dict | None) -> str:
    """Say how many corners recon.gap_pairs solved again, from the adjustment's statistics."""
    if not gaps or not gaps.get("pairs"):
        return "none (no column gap narrower than the limit)"
    line = (
        f"{gaps['corners_solved_again']} corners in {gaps['chains']} chains, "
        f"from {gaps['pairs']} pairs of observations"
    )
    if gaps.get("chains_without_anchor"):
        line += f"; {gaps['chains_without_anchor']} chains without an anchor left as adjusted"
    return line


def _weak_links_line(links: dict | None) -> str:
    """Say which parts of the flight the data did not place, from recon.weak_links' stats."""
    if not links or not links.get("tested"):
        return "not tested"
    out = []
    for verdict, key in (
        ("left out", "left_out"),
        ("kept, its place not measured", "weakly_linked_kept"),
        ("scale from the design", "scale_from_design"),
    ):
        for part in links.get(key, []):
            sigma = part.get("sigma_with_scale_mm")
            out.append(
                f"{verdict}: {html.escape(', '.join(part['images']))} "
                f"({part['shared_corners']} shared corners, placed to "
                f"{'unbounded' if sigma is None or sigma == float('inf') else f'{sigma:.1f} mm'})"
            )
    return "; ".join(out) or "none"


def _used(reconstruction: Reconstruction) -> int:
    return sum(p is not None for p in reconstruction.cams_from_trough)


def _corners_per_image(reconstruction: Reconstruction) -> bytes:
    obs = reconstruction.observations
    names = list(reconstruction.image_names) or list(obs.image_names)
    counts = np.zeros(len(names))
    if len(obs):
        kept = (
            obs.image_index[reconstruction.inlier]
            if len(reconstruction.inlier)
            else obs.image_index
        )
        counts = np.bincount(kept, minlength=len(names))[: len(names)]
    return plots.bars_png(names, counts, "corners kept per image", "corners")
