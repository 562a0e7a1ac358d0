"""Headless pictures of solids, meshes and point clouds, and gallery grids of them.

A small software renderer in numpy + Pillow (no display, no GPU, no OpenGL, no torch): an
orthographic camera that never moves (:data:`VIEW_FROM`, :data:`UP`), z-buffer rasterisation
of the tessellated triangles, Lambert shading with one fixed light plus ambient, one part
colour, and the solid's B-rep edges plus its silhouettes drawn as dark lines with a depth test
(hidden edges are not drawn), on white, supersampled for anti-aliasing.

Framing (:class:`Framing`): by default (``fit=True``) a picture frames the object's own
bounding box as the camera sees it, so the whole shape is drawn whatever its size and place (a
decoded model may leave the normalised cube, or be a speck in it); ``fit=False`` shows the
cube ``[-FRAME_CUBE, FRAME_CUBE]^3`` of normalised units, one fixed scale that cuts off what
leaves it. A picture's framing can be stored in its PNG (:func:`save_png`, :func:`load_png`),
so that pictures drawn apart can later be shown at one scale: :func:`at_one_scale` shrinks
the tiles of smaller shapes to the scale of the largest (a ground truth beside its
reconstruction: a size error stays visible), and a shape too small to read at that scale keeps
its own, which :func:`pair_gallery` and :func:`gallery` say in its caption.

Images are ``(H, W, 3) uint8`` RGB arrays throughout. :func:`render_job` is a
:data:`deepcad_lit.cad.workers.CloudJob`, so pictures of many models are made in the
fault-isolated workers of :mod:`deepcad_lit.cad.workers` (:func:`render_many`)::

    from deepcad_lit.cad.render import render_many, gallery, save_png
    images = render_many(["a.json", "b.step", vec])          # [(image | None, reason)]
    save_png(gallery([im if im is not None else r for im, r in images]), "gallery.png")

The modules, each one idea, importing only those above it:

- :mod:`.camera`: the fixed camera, :class:`Framing`, the world -> pixel mapping;
- :mod:`.canvas`: background and part colours, the size check, supersampling, the disc brush;
- :mod:`.raster`: z-buffer rasterisation of triangles, the depth and coverage filters;
- :mod:`.lines`: lines drawn with a depth test, the silhouettes of curved surfaces;
- :mod:`.mesh`: shaded pictures of triangle meshes (:func:`render_mesh`);
- :mod:`.solids`: a solid's B-rep edges and its picture (:func:`render_solid`);
- :mod:`.clouds`: pictures of point clouds (:func:`render_points`);
- :mod:`.text`: fonts, wrapping, placeholder tiles and captions;
- :mod:`.compose`: gallery grids, pair galleries, pictures at one scale;
- :mod:`.png`: PNG files with the picture's framing stored in them;
- :mod:`.items`: pictures of models from vectors and files, many in workers.
"""

# Every public name of the one module this package was, and _import_step (which
# benchmarks/pc2cad_scans.py imports); __all__ as it was.
from .camera import FIT_MARGIN, FRAME_CUBE, MARGIN, UP, VIEW_FROM, Framing, camera_basis
from .canvas import BACKGROUND, PART_COLOR, SUPERSAMPLE, Color
from .clouds import POINT_RADIUS, render_points, render_points_framed
from .compose import ONE_SCALE_MIN_SHARE, at_one_scale, gallery, pair_gallery, scale_note
from .items import (RENDER_SUFFIXES, _import_step, image_from_rows, render_item, render_job,
                    render_many)
from .mesh import (AMBIENT, DIFFUSE, EDGE_COLOR, EDGE_DEPTH_BIAS_PX, EDGE_WIDTH, LIGHT_FROM,
                   render_mesh, render_mesh_framed)
from .png import FRAME_KEY, load_png, save_png
from .solids import SMOOTH_EDGE_DEG, edge_polylines, render_solid, render_solid_framed
from .text import (CAPTION_LINES, PAIR_CAPTION_LINES, PLACEHOLDER_COLOR, TEXT_COLOR, caption,
                   placeholder)

__all__ = [
    "VIEW_FROM", "UP", "LIGHT_FROM", "PART_COLOR", "EDGE_COLOR", "FRAME_CUBE", "camera_basis",
    "Framing", "ONE_SCALE_MIN_SHARE", "render_mesh", "render_mesh_framed", "render_solid",
    "render_solid_framed", "render_points", "render_points_framed", "edge_polylines",
    "placeholder", "caption", "gallery", "pair_gallery", "at_one_scale", "scale_note",
    "save_png", "load_png", "render_item", "render_job", "image_from_rows", "render_many",
    "RENDER_SUFFIXES",
]
