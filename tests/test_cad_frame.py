"""The box frame of the point-cloud encoder: into it and back, and a decoded solid placed on
the scan it came from through its own box (a real model, whose dataset-frame box is not
centred, so the inverse of the scan's frame alone would put it elsewhere)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from deepcad_lit.cad.frame import BoxFrame, check_frame, frame_cloud, place_solid, solid_box


def test_the_frame_centres_the_box_at_0_75_and_maps_back():
    pts = np.random.default_rng(0).uniform([10, -5, 3], [50, 5, 4], size=(200, 3))
    frame = BoxFrame.fit(pts)
    mapped = frame.to_frame(pts)
    lo, hi = mapped.min(0), mapped.max(0)
    np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-12)
    assert (hi - lo).max() / 2 == pytest.approx(0.75)
    np.testing.assert_allclose(frame.from_frame(mapped), pts, atol=1e-9)
    # into one frame and out of another: one scale and one offset
    other = BoxFrame.fit(pts * 3 + 7)
    k, t = frame.then_out_of(other)
    np.testing.assert_allclose(k * pts + t, pts * 3 + 7, atol=1e-9)
    with pytest.raises(ValueError, match="no extent"):
        BoxFrame.fit(np.ones((5, 3)))
    with pytest.raises(ValueError, match="frame='centred'"):
        check_frame("centred")


def test_a_cloud_in_the_frame_keeps_its_normals_and_the_dataset_frame_is_the_cloud():
    rng = np.random.default_rng(1)
    cloud = np.concatenate([rng.uniform(0, 0.5, (64, 3)), rng.normal(size=(64, 3))], axis=1)
    framed = frame_cloud(cloud.astype(np.float32), "bbox")
    assert framed.dtype == np.float32
    np.testing.assert_array_equal(framed[:, 3:], cloud[:, 3:].astype(np.float32))
    np.testing.assert_allclose(np.abs(framed[:, :3]).max(), 0.75, rtol=1e-6)
    assert frame_cloud(cloud, "dataset") is cloud


def test_a_decoded_solid_is_placed_on_the_scans_box(deepcad_json_dir):
    """The solid in the dataset frame (its box from z = 0 up: not centred) placed on a scan of
    the same part x 40, moved: the placed box is the scan's. The inverse of the scan's frame
    alone (the dataset frame's mapping) misses it by the solid's own offset."""
    from deepcad_lit.cad import build_solid, load_json
    from deepcad_lit.cad.points import to_trimesh

    solid = build_solid(load_json(deepcad_json_dir / "00010065.json").normalize())
    lo, hi = solid_box(solid)
    assert np.abs((lo + hi) / 2).max() > 0.1                     # not centred
    mesh = to_trimesh(solid)
    mesh.apply_scale(40.0)
    mesh.apply_translation([100.0, -20.0, 5.0])
    scan = trimesh.sample.sample_surface(mesh, 2048, seed=0)[0]
    frame = BoxFrame.fit(scan)
    size = (mesh.bounds[1] - mesh.bounds[0]).max()
    p_lo, p_hi = solid_box(place_solid(solid, frame))
    np.testing.assert_allclose(p_lo, mesh.bounds[0], atol=0.01 * size)
    np.testing.assert_allclose(p_hi, mesh.bounds[1], atol=0.01 * size)
    old = solid.scale(1 / frame.scale).translate(tuple(frame.center))   # the inverse alone
    o_lo, o_hi = solid_box(old)
    assert np.abs((o_lo + o_hi) / 2 - mesh.bounds.mean(0)).max() > 0.05 * size
