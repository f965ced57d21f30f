"""The visibility raster's depth floor (``vbuffer.floor_t``, ``depth_floor``):
a face's pixels whose key is at or below the floor are skipped, so the floor
must bound every ``t`` that ``camera_hit`` computes for the face on its box,
rounding included.  Checked on every pixel of the box (not only the
triangle's span) of random and adversarial faces: vertices on pixel-centre
rays (the nearest vertex's own pixel hits at the face's smallest depth, up to
rounding), faces nearly edge-on, tiny faces far away, a scene a million units
from the origin; and the raster's keys equal the keys of every fragment
without the floor, on a stack of layers where the floor skips most pixels."""

import numpy as np
import pytest

import conftest
from hypothesis import given, settings, strategies as st
from numba import njit

from hivox._kernels import vbuffer as V
from hivox.rendering import shadows

W, H = 40, 30


def camera_array(eye, target, up, fov, verts):
    """The renderer's camera array for a camera and a mesh (its depth scale)."""
    cam = shadows.Camera(tuple(eye), tuple(target), tuple(up), fov)
    return shadows.camera_array(cam, W, H, verts)


@njit(cache=False)
def check_faces(cam, verts, faces, width, height):
    """Per face: (floor t or -1, hits on its box, the smallest t - floor over
    its hits relative to t (2.0 without hits), hits below the floor, hits
    whose key is below depth_floor)."""
    nf = faces.shape[0]
    out = np.zeros((nf, 5))
    for f in range(nf):
        s, x0, x1, y0, y1 = V.face_screen(cam, verts, faces, f, width, height)
        out[f, 0] = -2.0
        out[f, 2] = 2.0
        if x1 < x0:
            continue
        c = V.face_ray(cam, verts, faces, f)
        fl = V.floor_t(cam, c, x0, x1, y0, y1, width, height)
        key_floor = V.depth_floor(cam, c, x0, x1, y0, y1, width, height)
        out[f, 0] = fl
        for py in range(y0, y1 + 1):
            for px in range(x0, x1 + 1):
                dx, dy, dz = V.pixel_dir(cam, px, py, width, height)
                hit, t, u, v = V.camera_hit(dx, dy, dz, c)
                if not hit or t <= cam[14]:
                    continue
                out[f, 1] += 1
                if fl >= 0.0:
                    out[f, 2] = min(out[f, 2], (t - fl) / t)
                    if t < fl:
                        out[f, 3] += 1
                q = min(int(t * cam[15]), 0x7FFFFFFE)
                if ((q << 32) | f) < key_floor:
                    out[f, 4] += 1
    return out


def lattice_faces(cam_arr, rng, n, spread):
    """``n`` triangles whose vertices lie on pixel-centre rays at random
    depths (relative spread ``spread`` around depth 3)."""
    c, r, u, fwd = cam_arr[0:3], cam_arr[3:6], cam_arr[6:9], cam_arr[9:12]
    px = rng.integers(0, W, (n, 3)) + 0.5
    py = rng.integers(0, H, (n, 3)) + 0.5
    a = (2.0 * px / W - 1.0) * cam_arr[12]
    b = (1.0 - 2.0 * py / H) * cam_arr[13]
    d = fwd + a[..., None] * r + b[..., None] * u
    depth = 3.0 * (1.0 + spread * rng.uniform(-1, 1, (n, 3, 1)))
    v = (c + depth * d).reshape(-1, 3)
    return v, np.arange(3 * n).reshape(n, 3)


def scene(kind, seed):
    rng = np.random.default_rng(seed)
    eye = rng.uniform(-4, 4, 3) + [0.0, 0.0, 6.0]
    target = rng.uniform(-0.5, 0.5, 3)
    up = rng.normal(size=3)
    fov = float(rng.uniform(20, 100))
    base = camera_array(eye, target, up, fov, np.array([target]))
    if kind == "lattice":
        v, f = lattice_faces(base, rng, 60, rng.choice([0.0, 1e-9, 1e-3, 0.2]))
    elif kind == "edge_on":
        # the eye, two points and a third nudged off their plane by 1e-12 .. 1e-3
        c, fwd = base[0:3], base[9:12]
        p0 = c + 3.0 * fwd + rng.normal(0, 0.5, (40, 3))
        p1 = c + 3.0 * fwd + rng.normal(0, 0.5, (40, 3))
        w = rng.uniform(0.2, 0.8, (40, 1))
        p2 = c + w * (p0 - c) + (1 - w) * (p1 - c) * rng.uniform(0.5, 1.5, (40, 1))
        p2 += rng.normal(size=(40, 3)) * 10.0 ** rng.uniform(-12, -3, (40, 1))
        v = np.stack([p0, p1, p2], 1).reshape(-1, 3)
        f = np.arange(v.shape[0]).reshape(-1, 3)
    elif kind == "tiny_far":
        c, fwd = base[0:3], base[9:12]
        centre = c + 1e4 * fwd + rng.normal(0, 3e3, (50, 3))
        v = (centre[:, None, :] + rng.normal(0, 1e-2, (50, 3, 3))).reshape(-1, 3)
        f = np.arange(v.shape[0]).reshape(-1, 3)
    else:                                     # "offset": everything 1e6 from the origin
        v, f = lattice_faces(base, rng, 40, 0.3)
        off = np.array([1e6, -1e6, 1e6])
        eye, target, v = eye + off, target + off, v + off
    cam = camera_array(eye, target, up, fov, v)
    return cam, np.ascontiguousarray(v), np.ascontiguousarray(f, np.int64)


@settings(max_examples=40)
@given(kind=st.sampled_from(["lattice", "edge_on", "tiny_far", "offset"]),
       seed=st.integers(0, 2**31 - 1))
def test_the_floor_bounds_every_hit_of_its_box(kind, seed):
    cam, v, f = scene(kind, seed)
    out = check_faces(cam, v, f, W, H)
    assert out[:, 3].sum() == 0, "a hit below its face's floor t"
    assert out[:, 4].sum() == 0, "a key below its face's depth_floor"


def test_the_floor_is_tight_and_most_faces_have_one():
    """Pooled over many scenes: most faces with hits get a floor, and on the
    lattice faces (a vertex's own pixel hits at the smallest depth) some hits
    come within 1e-6 of their face's floor (so a floor without its rounding
    margins would be seen failing above); edge-on faces mostly get none."""
    lattice, edge = [], []
    for seed in range(30):
        for kind, pool in (("lattice", lattice), ("edge_on", edge)):
            cam, v, f = scene(kind, seed)
            out = check_faces(cam, v, f, W, H)
            pool.append(out[out[:, 1] > 0])
    lattice, edge = np.concatenate(lattice), np.concatenate(edge)
    assert (lattice[:, 0] >= 0).mean() > 0.8
    assert np.sum(lattice[:, 2] < 1e-6) > 50
    assert (edge[:, 0] < 0).mean() > 0.3


@njit(cache=False)
def keys_without_floor(cam, verts, faces, width, height):
    """Every fragment of every face, min'd, in face order, and how many
    fragment tests the floor would have skipped in that order."""
    keys = np.full(width * height, V.EMPTY_KEY, np.int64)
    no_uv = np.zeros((1, 3, 2))
    no_alpha = np.zeros((1, 1), np.float32)
    tests = 0
    skipped = 0
    for f in range(faces.shape[0]):
        s, x0, x1, y0, y1 = V.face_screen(cam, verts, faces, f, width, height)
        if x1 < x0:
            continue
        c = V.face_ray(cam, verts, faces, f)
        fl = V.depth_floor(cam, c, x0, x1, y0, y1, width, height)
        for py in range(y0, y1 + 1):
            xa, xb = V.row_span(s, py, x0, x1)
            for px in range(xa, xb + 1):
                q = py * width + px
                tests += 1
                if fl >= keys[q]:
                    skipped += 1
                key = V.fragment_key(cam, no_uv, no_alpha, np.float32(0.5), 0, f, c, px, py,
                                     width, height, V.EMPTY_KEY)
                if key < keys[q]:
                    keys[q] = key
    return keys, tests, skipped


def layers(seed, n_layers=40, per_layer=150):
    """Layers of small triangles (a few pixels each) over the whole image in
    random order: tilted ones at random depths, and flat ones (facing the
    camera) within 1e-9 of depth 6, whose fragments tie in the quantized
    depth and are told apart by the face index alone."""
    rng = np.random.default_rng(seed)
    cam0 = camera_array((0.0, -6.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 50.0,
                        np.zeros((1, 3)))
    c = cam0[0:3]
    parts = []
    for k in range(n_layers):
        v, _ = lattice_faces(cam0, rng, per_layer, 0.0)    # at depth 3, facing the camera
        if k % 2:
            v = c + (v - c) / 3.0 * (6.0 + rng.uniform(-1e-9, 1e-9))
        else:
            v = c + (v - c) / 3.0 * rng.uniform(3, 9) + rng.normal(0, 0.02, v.shape)
        parts.append(v)
    v = np.concatenate(parts)
    f = np.arange(v.shape[0]).reshape(-1, 3)
    f = f[rng.permutation(f.shape[0])]
    return np.ascontiguousarray(v), np.ascontiguousarray(f, np.int64)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_raster_keys_are_the_keys_without_the_floor(device, seed):
    if conftest.SIM and device != "cpu":
        if seed:
            pytest.skip("one seed in the simulator")
        v, f = layers(seed, 6, 16)        # the simulator runs each thread in Python
    else:
        v, f = layers(seed)
    sc = shadows.ShadowScene((v, f), image_size=(W, H), ground=False, resolution=8,
                             camera=shadows.Camera((0.0, -6.0, 0.0), (0.0, 0.0, 0.0),
                                                   (0.0, 0.0, 1.0), 50.0), device=device)
    keys = sc.host_keys(sc.rasterize())
    ref, tests, skipped = keys_without_floor(sc.cam, sc.verts, sc.faces, W, H)
    np.testing.assert_array_equal(keys, ref)
    assert (ref != V.EMPTY_KEY).mean() > 0.5
    assert skipped > 0.5 * tests          # the floor does skip most of this raster
