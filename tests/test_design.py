"""Trough designs: presets, geometry, and validation errors that name the file and key."""

from __future__ import annotations

import math

import numpy as np
import pytest

from recon.checks import InputError
from recon.design import design_from_toml, design_to_toml, load_design, preset_names
from recon.predict import edge_points_world

GOOD = """
name = "t"
focal_length = 1.0
[facets]
x_edges = [[-1.0, -0.1], [0.1, 1.0]]
y_edges = [[0.0, 1.0], [1.1, 2.0]]
"""


def test_presets_load_and_match_published_figures():
    assert {"et150", "ls3", "small"} <= set(preset_names())
    et = load_design("et150")
    assert (et.n_rows, et.n_cols) == (4, 7)
    assert et.focal_length_m == 1.71
    assert et.aperture_m == pytest.approx(5.77, abs=1e-9)
    # RP3 arcs: inner 1.639 m, outer 1.501 m (DOMAIN.md: facets about 1.7 x 1.6 m)
    assert et.facet_arc_widths_m() == pytest.approx([1.501, 1.639, 1.639, 1.501], abs=2e-3)
    assert 11.9 < et.length_m < 12.0 and et.module_pitch_m == pytest.approx(12.27)
    small = load_design("small")
    assert (small.n_rows, small.n_cols) == (2, 3)


def test_surface_normals_arcs_and_corners():
    d = load_design("et150")
    x = np.array([-2.0, 0.0, 1.3])
    n = d.surface_normal(x)
    tangent = np.stack([np.ones(3), np.zeros(3), d.surface_slope(x)], axis=1)
    assert np.allclose(np.einsum("ij,ij->i", n, tangent), 0.0)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    # arc length against numerical integration of sqrt(1 + (x / 2f)^2)
    xs = np.linspace(0.3, 2.5, 200_001)
    numeric = np.trapezoid(np.sqrt(1 + (xs / (2 * d.focal_length_m)) ** 2), xs)
    assert d.arc_length(0.3, 2.5) == pytest.approx(numeric, rel=1e-10)
    corners = d.corners_m()
    assert corners.shape == (4, 7, 4, 3)
    # corner 2 of facet (1, 3) is (x_max of row 1, y_max of col 3) on the surface
    c = corners[1, 3, 2]
    assert c[0] == d.x_edges_m[1, 1] and c[1] == d.y_edges_m[3, 1]
    assert c[2] == pytest.approx(c[0] ** 2 / (4 * 1.71))
    assert d.distance_to_focal_line(2.885) == pytest.approx(1.71 + 2.885**2 / 6.84)
    assert corners.reshape(-1, 3)[d.corner_index(1, 3, 2)].tolist() == c.tolist()


def test_toml_round_trip_and_collectors():
    d = load_design("et150")
    back = design_from_toml(design_to_toml(d))
    assert np.array_equal(back.x_edges_m, d.x_edges_m) and np.array_equal(
        back.y_edges_m, d.y_edges_m
    )
    collector = d.repeated(3, d.module_pitch_m)
    assert collector.n_cols == 21
    assert collector.y_edges_m[7, 0] == pytest.approx(12.27)
    again = design_from_toml(design_to_toml(collector))
    assert np.array_equal(again.y_edges_m, collector.y_edges_m)
    assert math.isclose(again.supports_y_m[-1], collector.supports_y_m[-1])


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("focal_length = 1.0", "focal_length = -1.0"), "focal_length must be > 0"),
        (("focal_length = 1.0", ""), "focal_length is required"),
        (("[0.1, 1.0]]", "[1.0, 0.1]]"), "facets.x_edges[1] = [1.0, 0.1]: min must be below max"),
        (("[0.1, 1.0]]", "[-0.5, 1.0]]"), "facets.x_edges[1] = [-0.5, 1.0] overlaps"),
        (
            ("y_edges = [[0.0, 1.0], [1.1, 2.0]]", "y_edges = []"),
            "facets.y_edges must be a non-empty",
        ),
        (('name = "t"', 'name = "t"\ncolour = "red"'), "unknown key ['colour']"),
        (("[facets]", "[receiver]\ndiameter = 3.0\n[facets]"), "receiver.diameter 3.0 m"),
        (("focal_length = 1.0", 'focal_length = "long"'), "focal_length must be a finite number"),
    ],
)
def test_validation_names_file_and_key(edit, message):
    text = GOOD.replace(*edit)
    with pytest.raises(InputError) as info:
        design_from_toml(text, "plant/trough.toml")
    assert str(info.value).startswith("plant/trough.toml: ")
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_bad_toml_and_missing_file(tmp_path):
    with pytest.raises(InputError, match="not valid TOML"):
        design_from_toml("focal_length = = 2", "x.toml")
    with pytest.raises(InputError, match="trough design not found"):
        load_design(tmp_path / "missing.toml")


def test_edge_points_world_walk_every_facet_edge_in_order():
    d = load_design("et150")
    t = np.linspace(0.0, 1.0, 5)
    expected = []  # facet by facet: the edges at x0, x1 (y running), then at y0, y1
    for x0, x1 in d.x_edges_m:
        xs = x0 + t * (x1 - x0)
        for y0, y1 in d.y_edges_m:
            ys = y0 + t * (y1 - y0)
            for x in (x0, x1):
                expected.append(np.stack([np.full(5, x), ys, np.full(5, d.surface_z(x))], 1))
            for y in (y0, y1):
                expected.append(np.stack([xs, np.full(5, y), d.surface_z(xs)], 1))
    assert np.array_equal(edge_points_world(d, 5), np.concatenate(expected))
