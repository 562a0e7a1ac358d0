"""The headless renderer: projection and framing, shading, edges and their depth test, real
DeepCAD models, point clouds, tiles and galleries, PNG files, and rendering in the
fault-isolated workers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from deepcad_lit.cad import render as R

SIZE = 128


def _box(size=1.0, at=(0.0, 0.0, 0.0)):
    from build123d import Box, Location
    return Location(tuple(at)) * Box(size, size, size)


def _expected_pixels(points: np.ndarray, size: int) -> np.ndarray:
    """(N, 2) pixel x, y of world ``points`` under the fixed camera at fit=False, derived
    from the public constants: the camera's basis and the framed cube."""
    basis = R.camera_basis()
    half = R.FRAME_CUBE * np.abs(basis[:2]).sum(axis=1).max() * (1 + R.MARGIN)
    q = points @ basis.T
    return np.stack([(q[:, 0] / half + 1) * size / 2, (1 - q[:, 1] / half) * size / 2], axis=1)


def _foreground(img: np.ndarray) -> np.ndarray:
    return np.any(img < 250, axis=2)


def _lum(img: np.ndarray) -> np.ndarray:
    return img.astype(np.float64) @ np.array([0.299, 0.587, 0.114])


def _bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(mask)
    return xs.min(), xs.max(), ys.min(), ys.max()


@pytest.fixture(scope="module")
def box_image() -> np.ndarray:
    return R.render_solid(_box(), size=SIZE, fit=False)


def test_box_lies_where_the_camera_projects_it_on_white(box_image):
    assert box_image.shape == (SIZE, SIZE, 3) and box_image.dtype == np.uint8
    corners = np.array([[x, y, z] for x in (-.5, .5) for y in (-.5, .5) for z in (-.5, .5)])
    px = _expected_pixels(corners, SIZE)
    x0, x1, y0, y1 = _bbox(_foreground(box_image))
    # The drawn box fills the projected corners' bounding box, to a pixel or two of line width.
    assert abs(x0 - px[:, 0].min()) <= 2 and abs(x1 - px[:, 0].max()) <= 2
    assert abs(y0 - px[:, 1].min()) <= 2 and abs(y1 - px[:, 1].max()) <= 2
    outside = np.ones((SIZE, SIZE), bool)
    outside[max(y0 - 1, 0):y1 + 2, max(x0 - 1, 0):x1 + 2] = False
    assert (box_image[outside] == 255).all()              # white background


def test_faces_get_different_shades_and_edges_are_darker(box_image):
    lum = _lum(box_image)
    # Centres of the three faces the camera sees (+x, -y, +z for VIEW_FROM = (+, -, +)).
    centres = np.array([[.5, 0, 0], [0, -.5, 0], [0, 0, .5]])
    assert np.sign(R.VIEW_FROM).tolist() == [1, -1, 1]
    px = np.floor(_expected_pixels(centres, SIZE)).astype(int)
    shades = [lum[y, x] for x, y in px]
    assert min(abs(a - b) for i, a in enumerate(shades) for b in shades[i + 1:]) > 8, shades
    assert min(shades) > 90                                  # not too dark to read
    # The vertical edge between +x and -y: a dark line, darker than either face.
    mid = np.floor(_expected_pixels(np.array([[.5, -.5, 0.0]]), SIZE)[0]).astype(int)
    x, y = mid
    line = lum[y - 1:y + 2, x - 1:x + 2].min()
    assert line < 0.6 * min(shades), (line, shades)


def test_hidden_box_changes_nothing_and_a_visible_one_does():
    from build123d import Compound

    toward_camera = np.asarray(R.VIEW_FROM) / np.linalg.norm(R.VIEW_FROM)
    big = R.render_solid(_box(), size=SIZE, fit=False)
    behind = _box(0.2, -0.9 * toward_camera)
    in_front = _box(0.2, 0.9 * toward_camera)
    assert np.array_equal(R.render_solid(Compound([_box(), behind]), size=SIZE, fit=False), big)
    changed = R.render_solid(Compound([_box(), in_front]), size=SIZE, fit=False) != big
    assert changed.any(axis=2).sum() > 50          # the same box in front is drawn, edges too


def test_real_models_render(deepcad_json_dir):
    from deepcad_lit.cad import InvalidSolidError, build_solid, load_json

    drawn = 0
    for path in sorted(deepcad_json_dir.glob("*.json"))[3:9]:      # past the 2,000-face gear
        try:
            solid = build_solid(load_json(path).normalize())
        except InvalidSolidError:
            continue
        img = R.render_solid(solid, size=SIZE)
        fg = _foreground(img).mean()
        assert 0.002 < fg < 0.9, (path.name, fg)
        assert (_lum(img) < 80).any(), path.name          # its edges are drawn
        blue = img[..., 2].astype(int) - img[..., 0] > 30          # the part's own colour
        if fg > 0.01:                           # (a thin plate seen edge-on is all lines)
            assert blue.sum() > 0.1 * _foreground(img).sum(), path.name
        drawn += 1
    assert drawn >= 3


def test_fixed_scale_shows_size_and_fit_frames_the_object(deepcad_json_dir):
    from build123d import scale

    from deepcad_lit.cad import build_solid, load_json

    solid = build_solid(load_json(deepcad_json_dir / "00010065.json").normalize())
    half = scale(solid, 0.5)
    full_img = R.render_solid(solid, SIZE, fit=False)
    half_img = R.render_solid(half, SIZE, fit=False)
    w_full = np.ptp(np.nonzero(_foreground(full_img))[1])
    w_half = np.ptp(np.nonzero(_foreground(half_img))[1])
    assert 0.4 < w_half / w_full < 0.6
    ratio = _foreground(half_img).sum() / _foreground(full_img).sum()
    assert 0.15 < ratio < 0.35
    # fit=True: both fill the picture alike.
    f_full, f_half = R.render_solid(solid, SIZE, fit=True), R.render_solid(half, SIZE, fit=True)
    assert abs(_foreground(f_full).sum() / _foreground(f_half).sum() - 1) < 0.05
    x0, x1, _, _ = _bbox(_foreground(f_full))
    assert x1 - x0 > 0.7 * SIZE


def test_render_mesh_colour_and_supersampling():
    from deepcad_lit.cad.points import tessellate

    v, f = tessellate(_box())
    red = R.render_mesh(v, f, None, size=64, color=(220, 40, 40))
    colourful = red[np.ptp(red.astype(int), axis=2) > 40]    # not the white, not the grey lines
    assert len(colourful) > 200
    assert (colourful[:, 0] > colourful[:, 2]).mean() > 0.95  # the part is red, not the default
    plain = R.render_mesh(v, f, None, size=64, supersample=1)
    levels = lambda im: len(np.unique(_lum(im)))         # noqa: E731
    assert levels(R.render_mesh(v, f, None, size=64)) > levels(plain)   # anti-aliased edges


def test_points_render_nearer_darker():
    toward = np.asarray(R.VIEW_FROM) / np.linalg.norm(R.VIEW_FROM)
    img = R.render_points(np.array([0.5 * toward, -0.5 * toward + [0.3, 0.3, 0]]), size=SIZE,
                          fit=False)
    assert img.shape == (SIZE, SIZE, 3)
    px = np.floor(_expected_pixels(np.array([0.5 * toward, -0.5 * toward + [0.3, 0.3, 0]]),
                                   SIZE)).astype(int)
    near, far = (_lum(img)[y, x] for x, y in px)
    assert near < far < 250
    rng = np.random.default_rng(0)
    sphere = rng.normal(size=(2000, 3))
    sphere = 0.6 * sphere / np.linalg.norm(sphere, axis=1, keepdims=True)
    fg = _foreground(R.render_points(sphere, size=SIZE, fit=False)).mean()
    assert 0.1 < fg < 0.6


def test_placeholder_caption_gallery_and_pairs(tmp_path):
    tile = R.placeholder("boolean failed: StdFail_NotDone in a long reason " * 3, 96)
    assert tile.shape == (96, 96, 3)
    assert (tile == R.PLACEHOLDER_COLOR).all(axis=2).mean() > 0.7
    assert (_lum(tile) < 100).any()                        # the text is written

    img = np.full((80, 80, 3), 200, np.uint8)
    cap = R.caption(img, "00010001.json " * 10)
    assert cap.shape[1] == 80 and 80 < cap.shape[0] < 80 + 60   # two lines at most
    assert np.array_equal(cap[:80], img) and (_lum(cap[80:]) < 128).any()

    g = R.gallery([img] * 4 + ["timeout after 30s"], captions=[f"m{i}" for i in range(5)],
                  cols=3, title="five")
    gap = 6
    assert g.shape[1] == 3 * 80 + 4 * gap
    one_line = R.caption(img, "m0").shape[0]
    assert g.shape[0] > 2 * one_line + 3 * gap              # two rows of captioned tiles + title
    assert not (g[:gap + 1] == 255).all()                   # the title is written on top
    with pytest.raises(ValueError):
        R.gallery([img], captions=["a", "b"])

    p = R.pair_gallery([img] * 3, [img, None, "invalid"], ["a", "b", "c"], cols=3)
    assert p.shape[1] == 3 * 160 + 4 * 10
    with pytest.raises(ValueError):
        R.pair_gallery([img], [], None)

    path = R.save_png(g, tmp_path / "sub" / "g.png")
    assert np.array_equal(np.asarray(Image.open(path).convert("RGB")), g)
    assert not list(path.parent.glob(".tmp-*"))


def test_render_job_in_the_workers(deepcad_json_dir, tmp_path):
    from deepcad_lit.cad import build_solid, export_step, load_json
    from deepcad_lit.cad.workers import sample_clouds

    json_path = deepcad_json_dir / "00010065.json"
    vec = load_json(json_path).to_vector("release")
    step = export_step(build_solid(load_json(json_path)), tmp_path / "model.step")
    broken = tmp_path / "broken.step"
    broken.write_text("ISO-10303-21; this is not a model\n")
    other = tmp_path / "x.obj"
    other.write_text("v 0 0 0\n")
    items = [vec, str(json_path), str(step), str(broken), str(other)]
    results = sample_clouds(items, n_points=48, job=R.render_job, workers=1, cache_dir=None,
                            timeout=60)
    assert [r.valid for r in results] == [True, True, True, False, False]
    images = [R.image_from_rows(r.points) for r in results[:3]]
    assert all(im.shape == (48, 48, 3) and _foreground(im).any() for im in images)
    # The worker's picture is the one made here; JSON and its quantised vector nearly agree.
    assert np.array_equal(images[0], R.render_item(vec, 48))
    assert (np.abs(images[0].astype(int) - images[1]).max(axis=2) > 40).mean() < 0.05
    assert "STEP" in results[3].reason
    assert "cannot render a .obj file" in results[4].reason
    # render_many: the same, as (image, reason) pairs.
    pairs = R.render_many([vec, str(broken)], size=48, workers=1)
    assert np.array_equal(pairs[0][0], images[0]) and pairs[0][1] is None
    assert pairs[1][0] is None and pairs[1][1] == results[3].reason


# --- whole pictures: each shape framed on its own bounding box ----------

def _ring(img: np.ndarray) -> np.ndarray:
    """The outermost pixels of a picture, (4 S - 4, 3)."""
    return np.concatenate([img[0], img[-1], img[1:-1, 0], img[1:-1, -1]])


def _assert_whole(img: np.ndarray, what: str) -> None:
    """Nothing drawn touches the picture's border, and the shape fills most of it."""
    assert (_ring(img) == 255).all(), f"{what}: shaded pixels on the border"
    fg = _foreground(img)
    assert fg.mean() > 0.02, f"{what}: blank ({fg.mean():.4f} shaded)"
    x0, x1, y0, y1 = _bbox(fg)
    assert max(x1 - x0, y1 - y0) > 0.6 * img.shape[0], f"{what}: drawn too small"


def _bar(length, thick, at):
    from build123d import Box, Location
    return Location(tuple(at)) * Box(length, thick, thick)


@pytest.mark.parametrize("what, solid", [
    ("a speck (0.01)", lambda: _box(0.01)),
    ("a box of 4 units, past the cube on every side", lambda: _box(4.0)),
    ("a box wholly outside the cube", lambda: _box(0.5, (3.0, -2.0, 1.5))),
    ("a box across the cube's face", lambda: _box(1.2, (0.9, 0.9, 0.0))),
    ("a long thin bar off centre", lambda: _bar(5.0, 0.05, (2.0, 1.0, -1.0))),
])
def test_every_shape_is_drawn_whole(what, solid):
    s = solid()
    img, frame = R.render_solid_framed(s, size=SIZE)
    assert np.array_equal(img, R.render_solid(s, size=SIZE))       # fit=True is the default
    _assert_whole(img, what)
    assert frame.half > 0


def test_the_fixed_cube_cuts_what_the_fit_draws_whole():
    # Why the default frames each shape: the cube's framing cuts a large box at the border and
    # misses one outside it entirely.
    assert not (_ring(R.render_solid(_box(4.0), SIZE, fit=False)) == 255).all()
    assert not _foreground(R.render_solid(_box(0.5, (6.0, -6.0, 0.0)), SIZE, fit=False)).any()
    assert _foreground(R.render_solid(_box(0.5, (6.0, -6.0, 0.0)), SIZE)).mean() > 0.02


def test_points_are_drawn_whole_too():
    rng = np.random.default_rng(1)
    cloud = rng.uniform(-1, 1, size=(2000, 3)) * [5.0, 0.2, 0.2] + [4.0, -3.0, 2.0]
    img, frame = R.render_points_framed(cloud, size=SIZE)
    _assert_whole(img, "a cloud far off centre")


def _with_ext(vec: np.ndarray, **levels: int) -> np.ndarray:
    """``vec`` with the named parameters of every Ext row set to the given levels."""
    from deepcad_lit.cad import macro as M
    out = vec.copy()
    ext = out[:, 0] == M.EXT_IDX
    for name, level in levels.items():
        out[ext, M.COL[name]] = level
    return out


@pytest.fixture(scope="module")
def real_vector(deepcad_json_dir) -> np.ndarray:
    from deepcad_lit.cad import load_json
    return load_json(deepcad_json_dir / "00010065.json").to_vector("release")   # one extrusion


def test_decoded_vectors_past_the_cube_and_specks_are_drawn_whole(real_vector, tmp_path):
    from deepcad_lit.cad import write_vec
    from deepcad_lit.cad.artifacts import export_model, framed_picture

    variants = {
        "as is": real_vector,
        "scaled up, off centre": _with_ext(real_vector, s=255, e1=255, p_x=250, p_y=250,
                                           p_z=220),
        "scaled up, across the cube's face": _with_ext(real_vector, s=255, e1=255, p_x=230),
        "a speck": _with_ext(real_vector, s=2, e1=130),
        "off centre, below": _with_ext(real_vector, p_x=5, p_y=250, p_z=3),
    }
    frames = {}
    for name, vec in variants.items():
        path = tmp_path / f"{len(frames)}.h5"
        write_vec(path, vec)
        export_model(str(path), 16, 0, step=False, stl=False, size=SIZE)
        img, frames[name] = framed_picture(path)
        assert isinstance(img, np.ndarray) and img.shape == (SIZE, SIZE, 3)
        _assert_whole(img, name)
        assert frames[name] is not None                  # the PNG keeps its framing
    moved, plain = frames["scaled up, off centre"], frames["as is"]
    assert moved.half > 1.2 * plain.half
    assert np.hypot(*np.subtract(moved.center, plain.center)) > 1.0     # off centre
    assert frames["a speck"].half < 0.1 * frames["as is"].half
    # The old framing (the normalised cube) drew nothing of the one outside it and cut the
    # one across its face at the border.
    from deepcad_lit.cad import build_solid
    outside = R.render_solid(build_solid(variants["scaled up, off centre"]), SIZE, fit=False)
    assert not _foreground(outside).any()
    across = R.render_solid(build_solid(variants["scaled up, across the cube's face"]), SIZE,
                            fit=False)
    assert not (_ring(across) == 255).all()


def _width(img: np.ndarray) -> int:
    x0, x1, _, _ = _bbox(_foreground(img))
    return int(x1 - x0)


def test_a_pair_is_shown_at_one_scale_where_both_fit(deepcad_json_dir):
    from build123d import scale

    from deepcad_lit.cad import build_solid, load_json

    gt = build_solid(load_json(deepcad_json_dir / "00010065.json").normalize())
    gt_img, gt_frame = R.render_solid_framed(gt, SIZE)
    twice_img, twice_frame = R.render_solid_framed(scale(gt, 2.0), SIZE)
    # Drawn apart, each fills its tile alike.
    assert abs(_width(gt_img) - _width(twice_img)) <= 2
    (a, b), zoom = R.at_one_scale([gt_img, twice_img], [gt_frame, twice_frame])
    assert zoom == [1.0, 1.0]
    assert np.array_equal(b, twice_img)                    # the larger keeps its picture
    assert 0.45 < _width(a) / _width(b) < 0.55             # the smaller: half as wide
    _assert_whole(b, "the larger of a pair")
    assert (_ring(a) == 255).all() and _foreground(a).any()
    assert R.scale_note(gt_frame, twice_frame, zoom) is None

    # Ten times as large: the ground truth would be a speck at one scale, so each keeps its
    # own and the caption says so.
    big_img, big_frame = R.render_solid_framed(scale(gt, 10.0), SIZE)
    (a, b), zoom = R.at_one_scale([gt_img, big_img], [gt_frame, big_frame])
    assert np.array_equal(a, gt_img) and np.array_equal(b, big_img)
    assert zoom[1] == 1.0 and zoom[0] == pytest.approx(10.0, rel=0.05)
    note = R.scale_note(gt_frame, big_frame, zoom)
    assert note.startswith("different scales: reconstruction") and note.endswith("x larger")
    assert "10" in note
    assert R.scale_note(big_frame, gt_frame, zoom[::-1]).endswith("x smaller")
    # A failed reconstruction (a reason, no framing) leaves the ground truth as it is.
    (a, b), zoom = R.at_one_scale([gt_img, "no solid"], [gt_frame, None])
    assert np.array_equal(a, gt_img) and b == "no solid" and zoom == [1.0, None]

    # The pair gallery does the same from the framings; without them, nothing is rescaled.
    same = R.pair_gallery([gt_img], [twice_img], ["p"])
    framed = R.pair_gallery([gt_img], [twice_img], ["p"], left_frames=[gt_frame],
                            right_frames=[twice_frame])
    assert same.shape == framed.shape and not np.array_equal(same, framed)
    apart = R.pair_gallery([gt_img], [big_img], ["p"], left_frames=[gt_frame],
                           right_frames=[big_frame])
    assert apart.shape[0] > same.shape[0]                 # the scale note's caption line


def test_save_png_keeps_the_framing(tmp_path):
    img, frame = R.render_solid_framed(_box(0.3, (1.0, 2.0, 0.0)), 48)
    R.save_png(img, tmp_path / "a.png", frame)
    back, back_frame = R.load_png(tmp_path / "a.png")
    assert np.array_equal(back, img) and back_frame == frame
    R.save_png(img, tmp_path / "b.png")
    assert R.load_png(tmp_path / "b.png")[1] is None
    assert R.Framing.from_json('{"center": [0, 0], "half": NaN}') is None


def test_the_main_jobs_reconstruction_gallery_uses_one_scale(real_vector, tmp_path,
                                                             monkeypatch):
    from types import SimpleNamespace

    from deepcad_lit.cad import write_vec
    from deepcad_lit.cad.artifacts import export_model
    from deepcad_lit.cad.workers import CloudResult
    from deepcad_lit.tasks import main

    paths, results = {}, {}
    recs = {"a": _with_ext(real_vector, e1=150),             # thinner: one scale
            "b": _with_ext(real_vector, s=255, e1=255, p_x=250, p_y=250, p_z=220)}
    for mid, rec in recs.items():
        for kind, vec in (("gt", real_vector), ("rec", rec)):
            path = tmp_path / f"{mid}_{kind}.h5"
            write_vec(path, vec)
            results[(kind, mid)] = CloudResult(export_model(str(path), 16, 0, step=False,
                                                            stl=False, size=64))
            paths[(kind, mid)] = str(path)
    calls = []
    real = R.pair_gallery

    def spy(*args, **kwargs):
        calls.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(R, "pair_gallery", spy)
    chosen = [SimpleNamespace(id="a"), SimpleNamespace(id="b")]
    out = main._pair_gallery(tmp_path / "gallery.png", chosen, paths, results)
    assert out.is_file()
    (kw,) = calls
    for kind, frames in (("gt", kw["left_frames"]), ("rec", kw["right_frames"])):
        assert frames == [R.load_png(Path(paths[(kind, m)]).with_suffix(".png"))[1]
                          for m in ("a", "b")]
    assert "one scale" in kw["title"]
