"""Ray-casting kernels against numpy references (CPU): intersections, normals, cameras, coverage."""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

from anyskill.kernels import render as rk
from tests.numpy_quaternions import qmul, qrot

DEV = "cpu"
SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX = 3, 4, 5, 6, 7


# ----------------------------------------------------------------------------- numpy references
def sdf(typ, p, s):
    """Signed distance to a shape in its frame, p (R, 3), Newton scale s (3,); exact for all but ellipsoids."""
    if typ == SPHERE:
        return np.linalg.norm(p, axis=-1) - s[0]
    if typ == CAPSULE:
        axis = np.zeros_like(p)
        axis[:, 2] = np.clip(p[:, 2], -s[1], s[1])
        return np.linalg.norm(p - axis, axis=-1) - s[0]
    if typ == BOX:
        q = np.abs(p) - s
        return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)
    if typ == CYLINDER:
        d = np.stack([np.linalg.norm(p[:, :2], axis=-1) - s[0], np.abs(p[:, 2]) - s[1]], -1)
        return np.minimum(d.max(-1), 0) + np.linalg.norm(np.maximum(d, 0), axis=-1)
    raise ValueError(typ)


def march(typ, ro, rd, s, t_max=50.0, iters=3000):
    """Sphere tracing in float64: (t or nan, closest approach to the surface along the ray)."""
    t = np.zeros(len(ro))
    closest = np.full(len(ro), np.inf)
    done = np.zeros(len(ro), bool)
    for _ in range(iters):
        d = sdf(typ, ro + t[:, None] * rd, s)
        closest = np.minimum(closest, np.where(done, closest, d))
        done |= (d < 1e-9) | (t > t_max)
        t = np.where(done, t, t + d)
    return np.where(t <= t_max, t, np.nan), closest


def ellipsoid_ref(ro, rd, s):
    o, d = ro / s, rd / s
    a, b, c = (d * d).sum(-1), (o * d).sum(-1), (o * o).sum(-1) - 1
    disc = b * b - a * c
    t = (-b - np.sqrt(np.maximum(disc, 0))) / a
    return np.where((disc >= 0) & (t > 0), t, np.nan), disc / a


def quat_to_matrix(q):
    return np.stack([qrot(q, e) for e in np.eye(3)], 1)


def look_at_reference(eye, target):
    """Camera rotation: columns right, up, back (looks along -z), z up."""
    f = (target - eye) / np.linalg.norm(target - eye)
    r = np.cross(f, [0, 0, 1.0])
    r /= np.linalg.norm(r)
    return np.stack([r, np.cross(r, f), -f], 1)


# ----------------------------------------------------------------------------- helpers
@wp.kernel
def _intersect(typ: int, scale: wp.vec3, ro: wp.array[wp.vec3], rd: wp.array[wp.vec3], t: wp.array[float], n: wp.array[wp.vec3]):
    i = wp.tid()
    ti = rk.intersect_shape(typ, ro[i], rd[i], scale)
    t[i] = ti
    if ti > 0.0:
        n[i] = rk.shape_normal(typ, ro[i] + ti * rd[i], scale)


def run_intersect(typ, scale, ro, rd):
    r = len(ro)
    t, n = wp.zeros(r, dtype=float, device=DEV), wp.zeros(r, dtype=wp.vec3, device=DEV)
    v = lambda x: wp.array(x.astype(np.float32), dtype=wp.vec3, device=DEV)  # noqa: E731
    wp.launch(_intersect, dim=r, inputs=[typ, wp.vec3(*scale), v(ro), v(rd)], outputs=[t, n], device=DEV)
    return t.numpy().astype(np.float64), n.numpy().astype(np.float64)


def random_rays(rng, bound, r=3000):
    """Rays from a sphere of radius 3 * bound aimed at points of a cube 0.8 * bound: hits and misses."""
    ro = rng.normal(size=(r, 3))
    ro *= 3 * bound / np.linalg.norm(ro, axis=-1, keepdims=True)
    aim = rng.uniform(-0.8 * bound, 0.8 * bound, size=(r, 3))
    rd = aim - ro
    return ro, rd / np.linalg.norm(rd, axis=-1, keepdims=True)


SHAPES = {
    "sphere": (SPHERE, np.array([0.3, 0.0, 0.0])),
    "capsule": (CAPSULE, np.array([0.1, 0.25, 0.0])),
    "box": (BOX, np.array([0.2, 0.05, 0.12])),
    "cylinder": (CYLINDER, np.array([0.15, 0.3, 0.0])),
}


def flat_capsule_scene(scale, pose, eye, width, height, fov_deg, **params):
    """One world holding one shape; the camera aims at the shape's origin from ``eye``. Returns image, hit_shape."""
    typ, s = scale
    body_q = wp.array(np.array([[[*pose[:3], *pose[3:]]]], np.float32), dtype=wp.transform, device=DEV)
    camera_pose = wp.zeros(1, dtype=wp.transform, device=DEV)
    rk.launch_camera_poses(body_q, 0, eye, camera_pose)
    shape_pose = wp.zeros((1, 1), dtype=wp.transform, device=DEV)
    ident = wp.array(np.array([[0, 0, 0, 0, 0, 0, 1]], np.float32), dtype=wp.transform, device=DEV)
    rk.launch_shape_poses(body_q, wp.array([0], dtype=wp.int32, device=DEV), ident, shape_pose)
    image = wp.zeros((1, height, width), dtype=wp.vec3, device=DEV)
    hit = wp.zeros((1, height, width), dtype=wp.int32, device=DEV)
    p = make_params(fov_deg, **params)
    rk.launch_render_worlds(camera_pose, shape_pose, wp.array([typ], dtype=wp.int32, device=DEV),
                            wp.array([s.astype(np.float32)], dtype=wp.vec3, device=DEV),
                            wp.array([[0.8, 0.5, 0.4]], dtype=wp.vec3, device=DEV), p, image, hit)  # fmt: skip
    return image.numpy()[0], hit.numpy()[0]


def make_params(fov_deg, *, shadows=1, silhouette=0, supersample=1, light=(0.0, 0.0, 1.0)):
    p = rk.RenderParams()
    p.tan_half_fov = math.tan(math.radians(fov_deg) / 2)
    p.supersample, p.silhouette, p.shadows, p.shape_count = supersample, silhouette, shadows, 1
    p.light_dir = wp.vec3(*(np.array(light) / np.linalg.norm(light)))
    p.light_color, p.ambient = wp.vec3(0.9, 0.9, 0.9), wp.vec3(0.3, 0.3, 0.3)
    p.sky_zenith, p.sky_horizon = wp.vec3(0.1, 0.3, 0.7), wp.vec3(0.6, 0.7, 0.8)
    p.ground_a, p.ground_b = wp.vec3(0.6, 0.6, 0.6), wp.vec3(0.4, 0.4, 0.4)
    p.checker_size, p.fog_distance, p.specular = 1.0, 40.0, 0.0
    return p


# ----------------------------------------------------------------------------- tests
class TestGeoTypes:
    def test_constants_match_newton(self):
        import newton

        g = newton.GeoType
        assert (rk.GEO_SPHERE, rk.GEO_CAPSULE, rk.GEO_ELLIPSOID, rk.GEO_CYLINDER, rk.GEO_BOX) == (
            int(g.SPHERE), int(g.CAPSULE), int(g.ELLIPSOID), int(g.CYLINDER), int(g.BOX))  # fmt: skip


class TestIntersections:
    @pytest.mark.parametrize("name", list(SHAPES))
    def test_against_sphere_tracing(self, name):
        typ, s = SHAPES[name]
        rng = np.random.default_rng(7)
        bound = np.linalg.norm(s) + s[0]
        ro, rd = random_rays(rng, bound)
        t, n = run_intersect(typ, s, ro, rd)
        t_ref, closest = march(typ, ro, rd, s)
        clear = np.isfinite(t_ref) | (closest > 1e-3)  # leave out grazing rays
        hit_ref = np.isfinite(t_ref)
        assert 0.15 < hit_ref.mean() < 0.85
        np.testing.assert_array_equal((t > 0)[clear], hit_ref[clear])
        both = hit_ref & (t > 0)
        np.testing.assert_allclose(t[both], t_ref[both], atol=2e-4)
        # normals: the SDF gradient, away from edges where it is undefined
        p = ro[both] + t[both, None] * rd[both]
        eps = 1e-5
        grad = np.stack([(sdf(typ, p + eps * e, s) - sdf(typ, p - eps * e, s)) / (2 * eps) for e in np.eye(3)], -1)
        smooth = np.abs(np.linalg.norm(grad, axis=-1) - 1) < 1e-3
        assert smooth.mean() > 0.9
        np.testing.assert_allclose(n[both][smooth], grad[smooth], atol=2e-3)

    def test_ellipsoid_against_closed_form(self):
        s = np.array([0.3, 0.1, 0.2])
        ro, rd = random_rays(np.random.default_rng(8), 0.3)
        t, n = run_intersect(ELLIPSOID, s, ro, rd)
        t_ref, margin = ellipsoid_ref(ro, rd, s)
        clear = np.abs(margin) > 1e-4
        np.testing.assert_array_equal((t > 0)[clear], np.isfinite(t_ref)[clear])
        both = np.isfinite(t_ref) & (t > 0)
        np.testing.assert_allclose(t[both], t_ref[both], atol=2e-4)
        p = ro[both] + t[both, None] * rd[both]
        g = p / s**2
        np.testing.assert_allclose(n[both], g / np.linalg.norm(g, axis=-1, keepdims=True), atol=2e-3)

    @pytest.mark.parametrize("name", list(SHAPES) + ["ellipsoid"])
    def test_ray_starting_inside_or_pointing_away_misses(self, name):
        typ, s = SHAPES[name] if name != "ellipsoid" else (ELLIPSOID, np.array([0.3, 0.1, 0.2]))
        ro = np.array([[0.0, 0.0, 0.01], [0.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
        rd = np.array([[1.0, 0.0, 0.0], [0.0, 0.6, 0.8], [1.0, 0.0, 0.0]])
        t, _ = run_intersect(typ, s, ro, rd)
        np.testing.assert_array_equal(t, -1.0)

    def test_axis_parallel_rays_hit_the_caps(self):
        t, n = run_intersect(CAPSULE, np.array([0.1, 0.25, 0.0]), np.array([[0.0, 0.0, 2.0], [0.05, 0.0, -2.0]]),
                             np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]]))  # fmt: skip
        np.testing.assert_allclose(t, [2.0 - 0.35, 2.0 - 0.25 - math.sqrt(0.1**2 - 0.05**2)], atol=1e-6)
        t, n = run_intersect(CYLINDER, np.array([0.1, 0.25, 0.0]), np.array([[0.05, 0.0, 2.0]]), np.array([[0.0, 0.0, -1.0]]))
        np.testing.assert_allclose(t, [1.75], atol=1e-6)
        np.testing.assert_allclose(n[0], [0, 0, 1], atol=1e-6)


class TestCameraPoses:
    def test_matches_numpy_look_at_and_target_projects_to_centre(self):
        rng = np.random.default_rng(2)
        n, nb, target = 5, 3, 1
        body_q = np.zeros((n, nb, 7), np.float32)
        body_q[:, :, :3] = rng.normal(size=(n, nb, 3))
        body_q[:, :, 6] = 1
        offset = np.array([3.0, 0.5, 1.2])
        for follow in (False, True):
            out = wp.zeros(n, dtype=wp.transform, device=DEV)
            rk.launch_camera_poses(wp.array(body_q, dtype=wp.transform, device=DEV), target, offset, out, follow=follow)
            got = out.numpy()
            for w in range(n):
                tgt = body_q[w, target, :3].astype(np.float64)
                eye = offset + (np.array([tgt[0], tgt[1], 0.0]) if follow else 0)
                np.testing.assert_allclose(got[w, :3], eye, atol=1e-5)
                np.testing.assert_allclose(quat_to_matrix(got[w, 3:]), look_at_reference(eye, tgt), atol=1e-5)
                local = quat_to_matrix(got[w, 3:]).T @ (tgt - eye)  # target in the camera frame
                np.testing.assert_allclose(local[:2], 0, atol=1e-5)
                assert local[2] < 0

    def test_looking_straight_down_is_finite(self):
        body_q = wp.array(np.array([[[0, 0, 0, 0, 0, 0, 1]]], np.float32), dtype=wp.transform, device=DEV)
        out = wp.zeros(1, dtype=wp.transform, device=DEV)
        rk.launch_camera_poses(body_q, 0, (0.0, 0.0, 3.0), out)
        R = quat_to_matrix(out.numpy()[0, 3:])
        np.testing.assert_allclose(R[:, 2], [0, 0, 1], atol=1e-6)  # back = up: looks down
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-5)


class TestShapePoses:
    def test_body_times_local_transform_and_static_shapes(self):
        rng = np.random.default_rng(5)
        n, nb = 3, 2
        q = rng.normal(size=(n, nb, 4))
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        body_q = np.concatenate([rng.normal(size=(n, nb, 3)), q], -1).astype(np.float32)
        lq = rng.normal(size=(3, 4))
        lq /= np.linalg.norm(lq, axis=-1, keepdims=True)
        local = np.concatenate([rng.normal(size=(3, 3)), lq], -1).astype(np.float32)
        shape_body = np.array([1, 0, -1], np.int32)
        out = wp.zeros((n, 3), dtype=wp.transform, device=DEV)
        rk.launch_shape_poses(wp.array(body_q, dtype=wp.transform, device=DEV), wp.array(shape_body, dtype=wp.int32, device=DEV),
                              wp.array(local, dtype=wp.transform, device=DEV), out)  # fmt: skip
        got = out.numpy()
        for w in range(n):
            for s, b in enumerate(shape_body):
                if b < 0:
                    np.testing.assert_allclose(got[w, s], local[s], atol=1e-6)
                    continue
                bp, bq = body_q[w, b, :3], body_q[w, b, 3:]
                np.testing.assert_allclose(got[w, s, :3], bp + qrot(bq, local[s, :3]), atol=1e-5)
                want_q = qmul(bq, local[s, 3:])
                assert abs(abs(np.dot(got[w, s, 3:], want_q)) - 1) < 1e-5


class TestRenderWorlds:
    @pytest.mark.parametrize("roll_deg", [0.0, 30.0, 90.0])
    def test_capsule_side_on_coverage_matches_projected_area(self, roll_deg):
        """Seen side-on from 10 m, a capsule covers (4 r h + pi r^2) / pixel^2 pixels; its axis is rolled
        by ``roll_deg`` in the image plane (about the view axis x)."""
        r, h, d, fov, res = 0.1, 0.3, 10.0, 7.0, 128
        a = math.radians(roll_deg)
        pose = np.array([0.0, 0.0, 1.5, math.sin(a / 2), 0, 0, math.cos(a / 2)])
        pixel = 2 * d * math.tan(math.radians(fov) / 2) / res  # [m] footprint of a pixel at the capsule
        want = (4 * r * h + math.pi * r * r) / pixel**2
        scene = ((CAPSULE, np.array([r, h, 0.0])), pose, (d, 0.0, 1.5), res, res, fov)
        mask, _ = flat_capsule_scene(*scene, silhouette=1, supersample=4)  # fractional coverage per pixel
        assert mask[..., 0].sum() == pytest.approx(want, rel=0.005)
        _, hit = flat_capsule_scene(*scene)
        if roll_deg == 30.0:  # edges not aligned with the pixel grid: centre samples count the area too
            assert (hit == 0).sum() == pytest.approx(want, rel=0.02)
        if roll_deg in (0.0, 90.0):
            rows, cols = np.nonzero(hit == 0)
            long_extent, short_extent = (rows, cols) if roll_deg == 0.0 else (cols, rows)
            assert (long_extent.max() - long_extent.min() + 1) * pixel == pytest.approx(2 * (h + r), abs=1.5 * pixel)
            assert (short_extent.max() - short_extent.min() + 1) * pixel == pytest.approx(2 * r, abs=1.5 * pixel)

    def test_silhouette_is_binary_and_matches_hits(self):
        image, hit = flat_capsule_scene((BOX, np.array([0.2, 0.3, 0.4])), np.array([0, 0, 1.0, 0, 0, 0, 1]),
                                        (3.0, 1.0, 1.5), 48, 40, 40.0, silhouette=1, supersample=1)  # fmt: skip
        assert set(np.unique(image)) == {0.0, 1.0}
        np.testing.assert_array_equal(image[..., 0] == 1.0, hit >= 0)
        np.testing.assert_array_equal(image[..., 0], image[..., 2])

    def test_sky_above_ground_below_and_shadow_under_a_sphere(self):
        args = ((SPHERE, np.array([0.3, 0, 0])), np.array([0, 0, 1.0, 0, 0, 0, 1]), (3.0, 0.0, 1.0), 65, 65, 60.0)
        lit, hit = flat_capsule_scene(*args, shadows=0)
        shaded, _ = flat_capsule_scene(*args, shadows=1)
        assert hit[32, 32] == 0 and (hit[0] == -1).all() and (hit[-1] == -1).all()
        top, bottom = lit[0].mean(0), lit[-1].mean(0)
        assert top[2] > top[0]  # blue sky
        assert abs(bottom[0] - bottom[2]) < 0.05  # grey ground
        # the sun is straight overhead: the ground point below the sphere (image row of z = 0 at x = 0) is darker
        row = 32 + int(round(1.0 / 3.0 / math.tan(math.radians(30)) * 32))
        assert shaded[row, 32].mean() < 0.7 * lit[row, 32].mean()
        np.testing.assert_allclose(shaded[:, :5], lit[:, :5])  # far from the shadow: unchanged

    def test_supersampling_blends_edges_only(self):
        args = ((SPHERE, np.array([0.3, 0, 0])), np.array([0, 0, 1.0, 0, 0, 0, 1]), (3.0, 0.0, 1.0), 33, 33, 30.0)
        one, hit = flat_capsule_scene(*args, silhouette=1, supersample=1)
        nine, _ = flat_capsule_scene(*args, silhouette=1, supersample=3)
        fractional = (nine[..., 0] > 0) & (nine[..., 0] < 1)
        assert fractional.any()
        assert set(np.unique(nine[~fractional, 0])) <= {0.0, 1.0}
        assert abs(nine[..., 0].sum() - one[..., 0].sum()) < 0.05 * one[..., 0].sum()

    def test_culling_with_more_shapes_than_one_mask_word(self):
        """40 spheres (two 32-bit mask words per row and column): culled and unculled renders agree exactly,
        shapes past the first word included."""
        rng = np.random.default_rng(3)
        count, height, width = 40, 36, 44
        centres = np.c_[rng.uniform(-0.8, 0.8, count), rng.uniform(-1.2, 1.2, count), rng.uniform(0.3, 1.8, count)]
        poses = np.c_[centres, np.zeros((count, 3)), np.ones(count)].astype(np.float32)
        shape_pose = wp.array(poses[None], dtype=wp.transform, device=DEV)
        typ = wp.array(np.full(count, SPHERE, np.int32), dtype=wp.int32, device=DEV)
        scale = wp.array(np.c_[rng.uniform(0.08, 0.2, count), np.zeros((count, 2))].astype(np.float32), dtype=wp.vec3, device=DEV)
        color = wp.array(rng.uniform(0.2, 0.9, (count, 3)).astype(np.float32), dtype=wp.vec3, device=DEV)
        target = wp.array(np.array([[[0, 0, 1.0, 0, 0, 0, 1]]], np.float32), dtype=wp.transform, device=DEV)
        camera_pose = wp.zeros(1, dtype=wp.transform, device=DEV)
        rk.launch_camera_poses(target, 0, (3.5, 0.4, 1.2), camera_pose)
        out = {}
        for cull in (0, 1):
            p = make_params(60.0, shadows=1, light=(0.5, 0.3, 1.0))
            p.shape_count, p.cull = count, cull
            image = wp.zeros((1, height, width), dtype=wp.vec3, device=DEV)
            hit = wp.zeros((1, height, width), dtype=wp.int32, device=DEV)
            rk.launch_render_worlds(camera_pose, shape_pose, typ, scale, color, p, image, hit)
            out[cull] = image.numpy(), hit.numpy()
        np.testing.assert_array_equal(out[1][0], out[0][0])
        np.testing.assert_array_equal(out[1][1], out[0][1])
        assert (out[0][1] >= 32).any() and ((out[0][1] >= 0) & (out[0][1] < 32)).any()
