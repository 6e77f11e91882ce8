"""The generated map: geometry, determinism, map.png detected back, map.yaml, PDF tiles."""

from __future__ import annotations

import math
import re

import numpy as np
import pupil_apriltags
import pytest
import yaml

from qr01.localization.errors import TagMapError
from qr01.localization.tagmap import (
    FAMILY_SIZE,
    LayoutSpec,
    generate_map,
    load_tag_map,
    parse_size,
    write_pdf_tiles,
)


def test_same_seed_same_map_other_seed_other_ids():
    a, b, c = (
        generate_map(1.5, 1.0, seed=3),
        generate_map(1.5, 1.0, seed=3),
        generate_map(1.5, 1.0, seed=4),
    )
    assert a.to_dict() == b.to_dict()
    assert [t.id for t in a.tags] != [t.id for t in c.tags]
    assert [(t.x_m, t.y_m) for t in a.tags] == [(t.x_m, t.y_m) for t in c.tags]


def test_jitter_is_seeded():
    spec = LayoutSpec(jitter_m=0.002)
    a, b = generate_map(1.0, 1.0, 5, spec), generate_map(1.0, 1.0, 5, spec)
    assert a.to_dict() == b.to_dict()
    assert [(t.x_m, t.y_m) for t in a.tags] != [
        (t.x_m, t.y_m) for t in generate_map(1.0, 1.0, 5).tags
    ]


def test_full_map_fits_the_family_and_has_three_sizes():
    m = generate_map(5.0, 7.0, seed=0)
    ids = [t.id for t in m.tags]
    assert len(ids) == len(set(ids)) <= FAMILY_SIZE
    assert all(0 <= i < FAMILY_SIZE for i in ids)
    assert sorted({t.printed_size_m for t in m.tags}) == pytest.approx([0.045, 0.099, 0.234])
    assert {t.yaw_deg for t in m.tags} == {0.0, 90.0, 180.0, 270.0}


def test_no_overlap_and_a_quiet_zone_of_one_cell(small_map):
    # Pairwise, independent of the placer: printed squares at least max(cell) apart on an axis.
    t = small_map.tags
    xy = np.array([[a.x_m, a.y_m] for a in t])
    half = np.array([a.printed_size_m / 2 for a in t])
    cell = np.array([a.cell_m for a in t])
    for i in range(len(t)):
        gap_x = np.abs(xy[:, 0] - xy[i, 0]) - half - half[i]
        gap_y = np.abs(xy[:, 1] - xy[i, 1]) - half - half[i]
        need = np.maximum(cell, cell[i]) - 1e-9
        sep = np.maximum(gap_x, gap_y)
        sep[i] = np.inf
        assert np.all(sep >= need), f"tag {t[i].id} too close to another"
        assert min(xy[i, 0] - half[i], xy[i, 1] - half[i]) >= cell[i] - 1e-9
        assert small_map.width_m - xy[i, 0] - half[i] >= cell[i] - 1e-9
        assert small_map.height_m - xy[i, 1] - half[i] >= cell[i] - 1e-9


def test_printed_size_is_nine_fifths_of_the_detector_size(small_map):
    for t in small_map.tags:
        assert t.printed_size_m == pytest.approx(t.size_m * 9 / 5)
        c = t.corners_map()
        assert np.linalg.norm(c[1] - c[0]) == pytest.approx(t.size_m)


def test_map_png_tags_are_detected_back_with_ids_centres_and_corners(small_map, small_png):
    assert small_png.shape == (2000, 2000)
    det = pupil_apriltags.Detector(families="tagStandard41h12", quad_decimate=1.0, nthreads=2)
    found = {d.tag_id: d for d in det.detect(small_png)}
    assert set(found) == {t.id for t in small_map.tags}
    res = small_map.png_metres_per_pixel
    for t in small_map.tags:
        d = found[t.id]
        # Stated convention: column = x / res, row = (H - y) / res, pixel centres at +0.5.
        col, row = t.x_m / res - 0.5, (small_map.height_m - t.y_m) / res - 0.5
        assert np.hypot(d.center[0] - 0.5 - col, d.center[1] - 0.5 - row) < 1.0
        exp = np.column_stack(
            [
                t.corners_map()[:, 0] / res - 0.5,
                (small_map.height_m - t.corners_map()[:, 1]) / res - 0.5,
            ]
        )
        np.testing.assert_allclose(np.asarray(d.corners) - 0.5, exp, atol=1.0)


def test_yaml_round_trip_and_fields(small_map, tmp_path):
    p = small_map.save(tmp_path / "map.yaml")
    data = yaml.safe_load(p.read_text())
    assert data["family"] == "tagStandard41h12"
    assert data["png_top_left_m"] == [0.0, 2.0]
    assert set(data["tags"][0]) == {
        "id",
        "x_m",
        "y_m",
        "z_m",
        "yaw_deg",
        "size_m",
        "printed_size_m",
    }
    back = load_tag_map(p)
    assert back.tags == small_map.tags
    assert back.png_metres_per_pixel == small_map.png_metres_per_pixel


def _write(tmp_path, data) -> str:
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return str(p)


def _good_entry(i: int) -> dict:
    return {"id": i, "x_m": 0.1 * i, "y_m": 0.2, "z_m": 0.0, "yaw_deg": 0.0, "size_m": 0.025}


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ({"family": "tag36h11", "tags": [_good_entry(1)]}, "family"),
        ({"tags": [_good_entry(1)]}, "missing field 'family'"),
        (
            {"family": "tagStandard41h12", "tags": [_good_entry(1), _good_entry(1)]},
            "duplicate id 1",
        ),
        (
            {
                "family": "tagStandard41h12",
                "tags": [{k: v for k, v in _good_entry(2).items() if k != "x_m"}],
            },
            "'x_m'",
        ),
        ({"family": "tagStandard41h12", "tags": [{**_good_entry(2), "id": 5000}]}, "'id'"),
        ({"family": "tagStandard41h12", "tags": [{**_good_entry(2), "size_m": "big"}]}, "'size_m'"),
        (
            {"family": "tagStandard41h12", "tags": [{**_good_entry(2), "printed_size_m": 0.025}]},
            "printed_size_m",
        ),
        ({"family": "tagStandard41h12", "tags": []}, "'tags'"),
        ("family: [unclosed", "not valid YAML"),
        ("just a string", "mapping"),
    ],
)
def test_bad_map_yaml_names_the_problem(tmp_path, data, needle):
    with pytest.raises(TagMapError, match=re.escape(needle)):
        load_tag_map(_write(tmp_path, data))


def test_missing_and_binary_map_files(tmp_path):
    with pytest.raises(TagMapError, match="cannot read"):
        load_tag_map(tmp_path / "nope.yaml")
    p = tmp_path / "bin.yaml"
    p.write_bytes(bytes(range(256)))
    with pytest.raises(TagMapError):
        load_tag_map(p)


def test_parse_size():
    assert parse_size("5x7") == (5.0, 7.0)
    assert parse_size("2.5X1") == (2.5, 1.0)
    for bad in ("5", "axb", "0x7", "5x7x2"):
        with pytest.raises(TagMapError):
            parse_size(bad)


def test_pdf_tiles_pages_and_numbering(small_map, tmp_path):
    p = tmp_path / "tiles.pdf"
    n = write_pdf_tiles(small_map, p, "A4")
    # A4 landscape minus 10 mm margins: 277 x 190 mm windows
    assert n == math.ceil(2.0 / 0.277) * math.ceil(2.0 / 0.190)
    raw = p.read_bytes()
    assert raw.startswith(b"%PDF")
    assert len(re.findall(rb"/Type\s*/Page[^s]", raw)) == n
    with pytest.raises(TagMapError, match="page"):
        write_pdf_tiles(small_map, tmp_path / "x.pdf", "Letter")
