"""Batched ray casting of primitive shapes: one thread per pixel of every world, one launch.

Five kernels, each with one launcher:

- :func:`compute_camera_poses` (one thread per world): a look-at camera per world, aimed at a
  body's origin from a fixed eye point (or one that follows the body horizontally), z up.
  Camera frame convention (as Newton's ``SensorCamera``): the camera looks along its local -z,
  local +x is image right and local +y image up.
- :func:`compute_shape_poses` (one thread per world and shape): world poses of a per-world
  shape template, ``body_q[w, shape_body[s]] * shape_transform[s]`` (static shapes, body -1,
  keep their transform).
- :func:`render_worlds` (one thread per world and pixel): a pinhole ray per sample through the
  world's shapes (bounding-sphere rejection, then the analytic ray-primitive test in the
  shape's frame), an analytic checkerboard ground plane at z = 0 and a sky gradient.
  Lambertian + ambient shading under one directional light, an optional shadow ray against the
  same primitives, optional supersampling, and a silhouette mode (1 where any shape is hit).
- :func:`compute_screen_bounds` (one thread per world), run first when ``RenderParams.cull`` is
  set: each shape's bounding sphere projected to a pixel rectangle, and the ground box its
  shadows can fall in, so that a pixel tests only the shapes that can cover it and most ground
  pixels cast no shadow ray. The image is the same with or without it (test).
- :func:`compute_pixel_masks` (one thread per world and row or column), after the bounds: a bit
  per shape for each image row and column inside its rectangle, so a pixel finds its shapes by
  one AND of two words instead of one rectangle test per shape.

Shape types and scales follow Newton (``newton.GeoType`` and ``Model.shape_scale``): sphere
(radius), capsule (radius, half-height of the cylinder part, axis local z), ellipsoid (three
semi-axes), cylinder (radius, half-height, axis z), box (three half-extents). Units: metres;
colours are linear-light RGB in [0, 1] on input and display (gamma 2.2) RGB in [0, 1] on output.
"""

from __future__ import annotations

import warp as wp

# Approximate division, square roots and transcendentals (CUDA --use_fast_math, -ffast-math on the CPU): a
# picture for CLIP needs no correctly rounded last bit, and every pixel pays for them.
wp.set_module_options({"fast_math": True})

__all__ = [
    "GEO_SPHERE",
    "GEO_CAPSULE",
    "GEO_ELLIPSOID",
    "GEO_CYLINDER",
    "GEO_BOX",
    "RenderParams",
    "intersect_sphere",
    "intersect_capsule",
    "intersect_ellipsoid",
    "intersect_cylinder",
    "intersect_box",
    "intersect_shape",
    "shape_normal",
    "shape_bounding_radius",
    "compute_camera_poses",
    "compute_shape_poses",
    "render_worlds",
    "launch_camera_poses",
    "launch_shape_poses",
    "compute_screen_bounds",
    "launch_screen_bounds",
    "compute_pixel_masks",
    "mask_words",
    "RENDER_BLOCK_DIM",
    "allocate_bounds",
    "launch_render_worlds",
]

# Newton's GeoType values (newton/_src/geometry/types.py; a test checks they agree).
GEO_SPHERE = wp.constant(3)
GEO_CAPSULE = wp.constant(4)
GEO_ELLIPSOID = wp.constant(5)
GEO_CYLINDER = wp.constant(6)
GEO_BOX = wp.constant(7)

_NO_HIT = wp.constant(-1.0)
_PARALLEL_EPS = wp.constant(1.0e-12)
_SHADOW_BIAS = wp.constant(1.0e-3)  # [m] shadow rays start this far off the surface


@wp.struct
class RenderParams:
    """Camera intrinsics and shading constants shared by all worlds of one render."""

    tan_half_fov: float  # tan(vertical field of view / 2)
    supersample: int  # samples per pixel along each image axis (1: one ray through the pixel centre)
    silhouette: int  # 1: white where any shape is hit, black elsewhere; no shading
    shadows: int  # 1: cast a shadow ray per lit point
    shape_count: int  # shapes of the template to draw (a prefix, e.g. only the humanoid's)
    light_dir: wp.vec3  # unit vector towards the light (world)
    light_color: wp.vec3  # directional light radiance (linear RGB)
    ambient: wp.vec3  # ambient radiance (linear RGB)
    sky_zenith: wp.vec3  # linear RGB straight up
    sky_horizon: wp.vec3  # linear RGB at the horizon (also the fog colour)
    ground_a: wp.vec3  # checkerboard albedo, tiles with even index sum
    ground_b: wp.vec3  # checkerboard albedo, odd
    checker_size: float  # [m] side of a ground tile; tiles are centred on the world origin's axes
    fog_distance: float  # [m] ground fades to the horizon colour as 1 - exp(-distance / fog_distance)
    specular: float  # Blinn-Phong highlight strength on shapes (0: none)
    cull: int  # 1: test a camera ray only against shapes whose screen rectangle holds its pixel, and a
    # ground point's shadow ray only inside its world's shadow box (same image, less work; needs
    # the bounds of :func:`compute_screen_bounds`)


# ----------------------------------------------------------------------------- ray-primitive tests
# All in the shape's local frame, ray direction ``rd`` of unit length; each returns the ray
# parameter [m] of the first entry into the solid, or -1 when the ray misses it or starts inside.


@wp.func
def intersect_sphere(ro: wp.vec3, rd: wp.vec3, radius: float) -> float:
    """Entry distance of a ray into a sphere of ``radius`` centred at the origin (-1: none)."""
    b = wp.dot(ro, rd)
    c = wp.dot(ro, ro) - radius * radius
    disc = b * b - c
    if c <= 0.0 or disc < 0.0:
        return _NO_HIT
    t = -b - wp.sqrt(disc)
    if t > 0.0:
        return t
    return _NO_HIT


@wp.func
def intersect_capsule(ro: wp.vec3, rd: wp.vec3, radius: float, half_height: float) -> float:
    """Entry distance into a capsule along local z: segment z in [-half_height, half_height], ``radius``."""
    a = rd[0] * rd[0] + rd[1] * rd[1]
    if a > _PARALLEL_EPS:
        b = ro[0] * rd[0] + ro[1] * rd[1]
        c = ro[0] * ro[0] + ro[1] * ro[1] - radius * radius
        disc = b * b - a * c
        if disc < 0.0:
            return _NO_HIT  # misses the infinite cylinder, which contains the capsule
        t = (-b - wp.sqrt(disc)) / a
        z = ro[2] + t * rd[2]
        if t > 0.0 and wp.abs(z) <= half_height:
            return t  # the caps lie inside the infinite cylinder: nothing is hit earlier
    # otherwise the first hit, if any, is on one of the end spheres
    t0 = intersect_sphere(ro - wp.vec3(0.0, 0.0, half_height), rd, radius)
    t1 = intersect_sphere(ro + wp.vec3(0.0, 0.0, half_height), rd, radius)
    if t0 < 0.0:
        return t1
    if t1 < 0.0:
        return t0
    return wp.min(t0, t1)


@wp.func
def intersect_ellipsoid(ro: wp.vec3, rd: wp.vec3, semi_axes: wp.vec3) -> float:
    """Entry distance into an axis-aligned ellipsoid with the given ``semi_axes`` (-1: none)."""
    o = wp.cw_div(ro, semi_axes)
    d = wp.cw_div(rd, semi_axes)
    a = wp.dot(d, d)
    b = wp.dot(o, d)
    c = wp.dot(o, o) - 1.0
    disc = b * b - a * c
    if c <= 0.0 or disc < 0.0:
        return _NO_HIT
    t = (-b - wp.sqrt(disc)) / a
    if t > 0.0:
        return t
    return _NO_HIT


@wp.func
def intersect_cylinder(ro: wp.vec3, rd: wp.vec3, radius: float, half_height: float) -> float:
    """Entry distance into a closed cylinder along local z, z in [-half_height, half_height] (-1: none)."""
    r2 = radius * radius
    rho2 = ro[0] * ro[0] + ro[1] * ro[1]
    if rho2 < r2 and wp.abs(ro[2]) < half_height:
        return _NO_HIT
    best = float(1.0e30)
    a = rd[0] * rd[0] + rd[1] * rd[1]
    if a > _PARALLEL_EPS:
        b = ro[0] * rd[0] + ro[1] * rd[1]
        disc = b * b - a * (rho2 - r2)
        if disc >= 0.0:
            t = (-b - wp.sqrt(disc)) / a
            if t > 0.0 and wp.abs(ro[2] + t * rd[2]) <= half_height:
                best = t
    if wp.abs(rd[2]) > _PARALLEL_EPS:
        for k in range(2):
            zc = half_height * (2.0 * float(k) - 1.0)
            t = (zc - ro[2]) / rd[2]
            px = ro[0] + t * rd[0]
            py = ro[1] + t * rd[1]
            if t > 0.0 and px * px + py * py <= r2 and t < best:
                best = t
    if best < 1.0e30:
        return best
    return _NO_HIT


@wp.func
def intersect_box(ro: wp.vec3, rd: wp.vec3, half_extents: wp.vec3) -> float:
    """Entry distance into an axis-aligned box with ``half_extents`` centred at the origin (slab test)."""
    t_near = float(-1.0e30)
    t_far = float(1.0e30)
    for i in range(3):
        if wp.abs(rd[i]) < _PARALLEL_EPS:
            if wp.abs(ro[i]) > half_extents[i]:
                return _NO_HIT
        else:
            inv = 1.0 / rd[i]
            t1 = (-half_extents[i] - ro[i]) * inv
            t2 = (half_extents[i] - ro[i]) * inv
            t_near = wp.max(t_near, wp.min(t1, t2))
            t_far = wp.min(t_far, wp.max(t1, t2))
    if t_near <= t_far and t_near > 0.0:
        return t_near
    return _NO_HIT


@wp.func
def intersect_shape(shape_type: int, ro: wp.vec3, rd: wp.vec3, scale: wp.vec3) -> float:
    """Entry distance into a shape of Newton type ``shape_type`` and ``scale`` (local frame; -1: none or unsupported)."""
    if shape_type == GEO_SPHERE:
        return intersect_sphere(ro, rd, scale[0])
    if shape_type == GEO_CAPSULE:
        return intersect_capsule(ro, rd, scale[0], scale[1])
    if shape_type == GEO_BOX:
        return intersect_box(ro, rd, scale)
    if shape_type == GEO_ELLIPSOID:
        return intersect_ellipsoid(ro, rd, scale)
    if shape_type == GEO_CYLINDER:
        return intersect_cylinder(ro, rd, scale[0], scale[1])
    return _NO_HIT


@wp.func
def shape_normal(shape_type: int, p: wp.vec3, scale: wp.vec3) -> wp.vec3:
    """Outward unit normal at surface point ``p`` of a shape (local frame)."""
    n = p
    if shape_type == GEO_CAPSULE:
        n = p - wp.vec3(0.0, 0.0, wp.clamp(p[2], -scale[1], scale[1]))
    elif shape_type == GEO_ELLIPSOID:
        n = wp.cw_div(p, wp.cw_mul(scale, scale))
    elif shape_type == GEO_CYLINDER:
        rho = wp.sqrt(p[0] * p[0] + p[1] * p[1])
        if wp.abs(wp.abs(p[2]) - scale[1]) < wp.abs(rho - scale[0]):
            n = wp.vec3(0.0, 0.0, wp.sign(p[2]))
        else:
            n = wp.vec3(p[0], p[1], 0.0)
    elif shape_type == GEO_BOX:
        q = wp.cw_div(p, scale)
        k = int(0)
        if wp.abs(q[1]) > wp.abs(q[k]):
            k = 1
        if wp.abs(q[2]) > wp.abs(q[k]):
            k = 2
        n = wp.vec3(0.0)
        n[k] = wp.sign(q[k])
    return wp.normalize(n)


@wp.func
def shape_bounding_radius(shape_type: int, scale: wp.vec3) -> float:
    """Radius [m] of a sphere about the shape's origin that contains it (0 for unsupported types)."""
    if shape_type == GEO_SPHERE:
        return scale[0]
    if shape_type == GEO_CAPSULE:
        return scale[0] + scale[1]
    if shape_type == GEO_BOX:
        return wp.length(scale)
    if shape_type == GEO_ELLIPSOID:
        return wp.max(scale[0], wp.max(scale[1], scale[2]))
    if shape_type == GEO_CYLINDER:
        return wp.sqrt(scale[0] * scale[0] + scale[1] * scale[1])
    return 0.0


# ----------------------------------------------------------------------------- scene queries
@wp.func
def _trace_shapes(
    w: int,
    ro: wp.vec3,
    rd: wp.vec3,
    t_max: float,
    shape_pose: wp.array2d[wp.transform],
    shape_type: wp.array[wp.int32],
    shape_scale: wp.array[wp.vec3],
    shape_count: int,
    any_hit: int,
    row_mask: wp.array3d[wp.uint32],
    col_mask: wp.array3d[wp.uint32],
    use_masks: int,
    i: int,
    j: int,
):
    """Nearest shape hit by a world-frame ray before ``t_max``: (t, shape index or -1). ``any_hit``: stop at the first.

    With ``use_masks``, only the shapes whose screen rectangle holds pixel (row ``i``, column ``j``)
    are tested: the set bits of ``row_mask[w, i] & col_mask[w, j]`` (:func:`compute_pixel_masks`); only
    for rays from the camera through that pixel."""
    best_t = t_max
    best_s = int(-1)
    if use_masks == 0:
        for s in range(shape_count):
            best_t, best_s, stop = _test_shape(w, s, ro, rd, best_t, best_s, shape_pose, shape_type, shape_scale, any_hit)
            if stop != 0:
                break
        return best_t, best_s
    for k in range(row_mask.shape[2]):
        m = row_mask[w, i, k] & col_mask[w, j, k]
        s = k * 32
        while m != wp.uint32(0):
            if (m & wp.uint32(1)) != wp.uint32(0):
                best_t, best_s, stop = _test_shape(w, s, ro, rd, best_t, best_s, shape_pose, shape_type, shape_scale,
                                                   any_hit)  # fmt: skip
                if stop != 0:
                    return best_t, best_s
            m = m >> wp.uint32(1)
            s += 1
    return best_t, best_s


@wp.func
def _test_shape(
    w: int,
    s: int,
    ro: wp.vec3,
    rd: wp.vec3,
    best_t: float,
    best_s: int,
    shape_pose: wp.array2d[wp.transform],
    shape_type: wp.array[wp.int32],
    shape_scale: wp.array[wp.vec3],
    any_hit: int,
):
    """One shape against the ray: the nearer of (``best_t``, ``best_s``) and its hit, and 1 if an any-hit query may stop."""
    X = shape_pose[w, s]
    typ = shape_type[s]
    scale = shape_scale[s]
    # bounding sphere about the shape origin: skip unless it is hit in front of the best so far
    radius = shape_bounding_radius(typ, scale)
    oc = ro - wp.transform_get_translation(X)
    b = wp.dot(oc, rd)
    c = wp.dot(oc, oc) - radius * radius
    disc = b * b - c
    if disc < 0.0 or (c > 0.0 and b > 0.0):
        return best_t, best_s, 0
    if -b - wp.sqrt(disc) >= best_t:
        return best_t, best_s, 0
    q = wp.transform_get_rotation(X)
    t = intersect_shape(typ, wp.quat_rotate_inv(q, oc), wp.quat_rotate_inv(q, rd), scale)
    if t > 0.0 and t < best_t:
        return t, s, any_hit
    return best_t, best_s, 0


@wp.func
def _gamma(x: float) -> float:
    """x ** (1 / 2.2) for x in [0, 1] from three square roots (a minimax fit; error under 1.1e-3, a quarter
    of a uint8 step, and under 7e-4 above x = 1e-4): three ``pow`` calls per pixel took a quarter of the CPU
    render time."""
    s1 = wp.sqrt(wp.clamp(x, 0.0, 1.0))
    s2 = wp.sqrt(s1)
    s3 = wp.sqrt(s2)
    return wp.clamp(0.93015603 * s1 + 0.14339662 * s2 - 0.02588254 * s3 - 0.04833501 * s1 * s1, 0.0, 1.0)


@wp.func
def _linear_to_display(c: wp.vec3) -> wp.vec3:
    return wp.vec3(_gamma(c[0]), _gamma(c[1]), _gamma(c[2]))


@wp.func
def _shade_ray(
    w: int,
    ro: wp.vec3,
    rd: wp.vec3,
    shape_pose: wp.array2d[wp.transform],
    shape_type: wp.array[wp.int32],
    shape_scale: wp.array[wp.vec3],
    shape_color: wp.array[wp.vec3],
    params: RenderParams,
    row_mask: wp.array3d[wp.uint32],
    col_mask: wp.array3d[wp.uint32],
    shadow_box: wp.array[wp.vec4],
    i: int,
    j: int,
):
    """Linear RGB seen along the camera ray through pixel (row ``i``, column ``j``), and the index of the
    shape hit (-1: ground or sky). ``shape_color`` is linear RGB."""
    t_ground = float(1.0e30)
    if rd[2] < 0.0 and ro[2] > 0.0:
        t_ground = -ro[2] / rd[2]
    t, s = _trace_shapes(w, ro, rd, t_ground, shape_pose, shape_type, shape_scale, params.shape_count, 0,
                         row_mask, col_mask, params.cull, i, j)
    L = params.light_dir
    if params.silhouette != 0:
        if s >= 0:
            return wp.vec3(1.0), s
        return wp.vec3(0.0), s
    if s < 0 and t_ground >= 1.0e30:
        h = wp.sqrt(wp.max(rd[2], 0.0))
        return wp.lerp(params.sky_horizon, params.sky_zenith, h), s
    p = ro + t * rd
    n = wp.vec3(0.0, 0.0, 1.0)
    albedo = wp.vec3(0.0)
    if s >= 0:
        q = wp.transform_get_rotation(shape_pose[w, s])
        p_local = wp.quat_rotate_inv(q, p - wp.transform_get_translation(shape_pose[w, s]))
        n = wp.quat_rotate(q, shape_normal(shape_type[s], p_local, shape_scale[s]))
        albedo = shape_color[s]
    else:
        u = wp.floor(p[0] / params.checker_size + 0.5)
        v = wp.floor(p[1] / params.checker_size + 0.5)
        if int(u + v) % 2 == 0:
            albedo = params.ground_a
        else:
            albedo = params.ground_b
    n_dot_l = wp.dot(n, L)
    lit = float(0.0)
    if n_dot_l > 0.0:
        lit = 1.0
        trace = params.shadows
        if trace != 0 and params.cull != 0 and s < 0:  # ground outside every shape's shadow: lit
            b = shadow_box[w]
            if p[0] < b[0] or p[0] > b[1] or p[1] < b[2] or p[1] > b[3]:
                trace = 0
        if trace != 0:
            t_block, s_block = _trace_shapes(w, p + n * _SHADOW_BIAS, L, 1.0e30, shape_pose, shape_type, shape_scale,
                                             params.shape_count, 1, row_mask, col_mask, 0, i, j)  # fmt: skip
            if s_block >= 0:
                lit = 0.0
    # hemisphere ambient: surfaces facing down see the ground, facing up the sky
    sky_weight = 0.65 + 0.35 * n[2]
    color = wp.cw_mul(albedo, params.ambient * sky_weight + params.light_color * (lit * wp.max(n_dot_l, 0.0)))
    if s >= 0 and lit > 0.0 and params.specular > 0.0:
        hv = wp.normalize(L - rd)
        color = color + params.light_color * (params.specular * wp.pow(wp.max(wp.dot(n, hv), 0.0), 32.0))
    if s < 0:
        fog = 1.0 - wp.exp(-t / params.fog_distance)
        color = wp.lerp(color, params.sky_horizon, fog)
    return color, s


# ----------------------------------------------------------------------------- kernels
@wp.kernel
def compute_camera_poses(
    body_q: wp.array2d[wp.transform],
    target_body: int,
    eye_offset: wp.vec3,
    follow: int,
    look_at_offset: wp.vec3,
    mix_body: int,
    mix: float,
    camera_pose: wp.array[wp.transform],
):
    """Look-at camera of world w: eye at ``eye_offset`` [m] (world origin at 0; with ``follow``, shifted by
    the target's x, y), aimed at the origin of body ``target_body`` (per-world index), moved a share
    ``mix`` of the way to body ``mix_body``'s origin, plus ``look_at_offset`` (world frame), z up.

    The camera's local -z is the view direction, +x image right, +y image up.
    """
    w = wp.tid()
    target = wp.transform_get_translation(body_q[w, target_body])
    if mix != 0.0:
        target = target + mix * (wp.transform_get_translation(body_q[w, mix_body]) - target)
    target = target + look_at_offset
    eye = eye_offset
    if follow != 0:
        eye = eye_offset + wp.vec3(target[0], target[1], 0.0)
    fwd = target - eye
    if wp.length(fwd) < 1.0e-6:
        fwd = wp.vec3(-1.0, 0.0, 0.0)
    fwd = wp.normalize(fwd)
    right = wp.cross(fwd, wp.vec3(0.0, 0.0, 1.0))
    if wp.length(right) < 1.0e-6:  # looking straight up or down: keep world y as image right
        right = wp.vec3(0.0, 1.0, 0.0)
    right = wp.normalize(right)
    up = wp.cross(right, fwd)
    R = wp.matrix_from_cols(right, up, -fwd)
    camera_pose[w] = wp.transform(eye, wp.normalize(wp.quat_from_matrix(R)))


@wp.kernel
def compute_shape_poses(
    body_q: wp.array2d[wp.transform],
    shape_body: wp.array[wp.int32],
    shape_transform: wp.array[wp.transform],
    shape_pose: wp.array2d[wp.transform],
):
    """World pose of template shape s in world w: its body's pose times its body-local transform."""
    w, s = wp.tid()
    b = shape_body[s]
    if b >= 0:
        shape_pose[w, s] = wp.transform_multiply(body_q[w, b], shape_transform[s])
    else:
        shape_pose[w, s] = shape_transform[s]


@wp.func
def _pixel_of(m: float, tan_half: float, size: int) -> float:
    """Continuous pixel coordinate (centres at 0, 1, ...) of image-plane coordinate ``m`` (tangent units) along
    an axis of ``size`` pixels; columns grow with m, rows against it (the caller flips)."""
    return (m / tan_half + 1.0) * 0.5 * float(size) - 0.5


@wp.kernel
def compute_screen_bounds(
    camera_pose: wp.array[wp.transform],
    shape_pose: wp.array2d[wp.transform],
    shape_type: wp.array[wp.int32],
    shape_scale: wp.array[wp.vec3],
    params: RenderParams,
    width: int,
    height: int,
    shape_rect: wp.array2d[wp.vec4],
    shadow_box: wp.array[wp.vec4],
):
    """World w's culling bounds, from each shape's bounding sphere (conservative, one pixel and 1 cm of margin).

    ``shape_rect[w, s]`` = (first row, last row, first column, last column) of the pixels whose
    camera rays can hit shape s (all pixels when the sphere reaches behind the eye's plane, none
    when it lies entirely behind the camera). ``shadow_box[w]`` = (x min, x max, y min, y max) [m] of
    the ground points whose ray towards the light can meet any shape.
    """
    w = wp.tid()
    X = camera_pose[w]
    eye = wp.transform_get_translation(X)
    q = wp.transform_get_rotation(X)
    tan_y = params.tan_half_fov
    tan_x = tan_y * float(width) / float(height)
    L = params.light_dir
    big = float(1.0e9)
    box = wp.vec4(big, -big, big, -big)
    for s in range(params.shape_count):
        c = wp.transform_get_translation(shape_pose[w, s])
        r = shape_bounding_radius(shape_type[s], shape_scale[s])
        cc = wp.quat_rotate_inv(q, c - eye)  # camera frame: looks along -z
        d = -cc[2]
        rect = wp.vec4(-big, big, -big, big)
        if d + r <= 0.0:
            rect = wp.vec4(big, -big, big, -big)  # behind the camera: never hit
        elif d > r * 1.001 + 1.0e-4:
            # image-plane extents of the sphere along x and y: tangents from the eye in each plane
            den = d * d - r * r
            rx = r * wp.sqrt(cc[0] * cc[0] + den)
            ry = r * wp.sqrt(cc[1] * cc[1] + den)
            j0 = _pixel_of((cc[0] * d - rx) / den, tan_x, width) - 1.0
            j1 = _pixel_of((cc[0] * d + rx) / den, tan_x, width) + 1.0
            # rows grow downwards: row = (1 - y / tan_y) * height / 2 - 0.5
            i0 = float(height) - 1.0 - _pixel_of((cc[1] * d + ry) / den, tan_y, height) - 1.0
            i1 = float(height) - 1.0 - _pixel_of((cc[1] * d - ry) / den, tan_y, height) + 1.0
            rect = wp.vec4(i0, i1, j0, j1)
        shape_rect[w, s] = rect
        # ground points p whose ray p + t L passes within r of c: t in [(cz - r) / Lz, (cz + r) / Lz]
        if L[2] > 1.0e-6:
            t1 = (c[2] + r) / L[2]
            if t1 > 0.0:
                t0 = wp.max((c[2] - r) / L[2], 0.0)
                pad = r + 0.01
                box = wp.vec4(
                    wp.min(box[0], c[0] - pad - wp.max(t0 * L[0], t1 * L[0])),
                    wp.max(box[1], c[0] + pad - wp.min(t0 * L[0], t1 * L[0])),
                    wp.min(box[2], c[1] - pad - wp.max(t0 * L[1], t1 * L[1])),
                    wp.max(box[3], c[1] + pad - wp.min(t0 * L[1], t1 * L[1])),
                )
        else:
            box = wp.vec4(-big, big, -big, big)  # light at or under the horizon: no bound
    shadow_box[w] = box


@wp.kernel
def compute_pixel_masks(
    shape_rect: wp.array2d[wp.vec4],
    shape_count: int,
    row_mask: wp.array3d[wp.uint32],
    col_mask: wp.array3d[wp.uint32],
):
    """Bit s % 32 of word s / 32 of ``row_mask[w, k]`` (``col_mask[w, k]``): row (column) k lies within shape s's
    screen rectangle. A pixel's rectangle test is then one AND of its row's and its column's words,
    two loads instead of one per shape (thread (w, k), k up to the larger image side)."""
    w, k = wp.tid()
    x = float(k)
    for word in range(row_mask.shape[2]):
        rows = wp.uint32(0)
        cols = wp.uint32(0)
        bit = wp.uint32(1)
        for b in range(32):
            s = word * 32 + b
            if s < shape_count:
                r = shape_rect[w, s]
                if x >= r[0] and x <= r[1]:
                    rows = rows | bit
                if x >= r[2] and x <= r[3]:
                    cols = cols | bit
            bit = bit << wp.uint32(1)
        if k < row_mask.shape[1]:
            row_mask[w, k, word] = rows
        if k < col_mask.shape[1]:
            col_mask[w, k, word] = cols


@wp.kernel
def render_worlds(
    camera_pose: wp.array[wp.transform],
    shape_pose: wp.array2d[wp.transform],
    shape_type: wp.array[wp.int32],
    shape_scale: wp.array[wp.vec3],
    shape_color: wp.array[wp.vec3],
    params: RenderParams,
    row_mask: wp.array3d[wp.uint32],
    col_mask: wp.array3d[wp.uint32],
    shadow_box: wp.array[wp.vec4],
    image: wp.array3d[wp.vec3],
    hit_shape: wp.array3d[wp.int32],
):
    """Pixel (row i, column j) of world w: display RGB in [0, 1] and the shape hit by its centre-most sample."""
    w, i, j = wp.tid()
    height = image.shape[1]
    width = image.shape[2]
    X = camera_pose[w]
    ro = wp.transform_get_translation(X)
    q = wp.transform_get_rotation(X)
    ss = params.supersample
    inv_ss = 1.0 / float(ss)
    tan_y = params.tan_half_fov
    tan_x = tan_y * float(width) / float(height)
    acc = wp.vec3(0.0)
    centre = ss / 2
    for si in range(ss):
        for sj in range(ss):
            x = (2.0 * (float(j) + (float(sj) + 0.5) * inv_ss) / float(width) - 1.0) * tan_x
            y = (1.0 - 2.0 * (float(i) + (float(si) + 0.5) * inv_ss) / float(height)) * tan_y
            rd = wp.normalize(wp.quat_rotate(q, wp.vec3(x, y, -1.0)))
            color, s = _shade_ray(w, ro, rd, shape_pose, shape_type, shape_scale, shape_color, params, row_mask,
                                  col_mask, shadow_box, i, j)  # fmt: skip
            acc = acc + color
            if si == centre and sj == centre:
                hit_shape[w, i, j] = s
    acc = acc / float(ss * ss)
    if params.silhouette != 0:
        image[w, i, j] = acc
    else:
        image[w, i, j] = _linear_to_display(acc)


# ----------------------------------------------------------------------------- launchers
def launch_camera_poses(body_q, target_body: int, eye_offset, camera_pose, *, follow: bool = False,
                        look_at_offset=(0.0, 0.0, 0.0), mix_body: int = 0, mix: float = 0.0, device=None) -> None:  # fmt: skip
    """Aim one camera per world at body ``target_body`` of ``body_q`` (num_worlds, bodies) transforms.

    Inputs: ``eye_offset`` (3,) [m] eye position relative to the world origin (x, y relative to the
    target with ``follow``); the look-at point is the target's origin moved a share ``mix`` towards
    body ``mix_body``'s, plus ``look_at_offset`` (3,) [m].
    Output: ``camera_pose`` (num_worlds,) transforms, camera looks along -z.
    """
    vec = lambda v: wp.vec3(*[float(x) for x in v])  # noqa: E731
    wp.launch(
        compute_camera_poses,
        dim=body_q.shape[0],
        inputs=[body_q, int(target_body), vec(eye_offset), int(bool(follow)), vec(look_at_offset), int(mix_body),
                float(mix)],
        outputs=[camera_pose],
        device=device or body_q.device,
    )


def launch_shape_poses(body_q, shape_body, shape_transform, shape_pose, *, device=None) -> None:
    """World poses ``shape_pose`` (num_worlds, shapes) of a shape template.

    Inputs: ``body_q`` (num_worlds, bodies) transforms, ``shape_body`` (shapes,) int32 per-world body
    index (-1: static), ``shape_transform`` (shapes,) body-local (static: world) transforms.
    """
    wp.launch(
        compute_shape_poses,
        dim=shape_pose.shape,
        inputs=[body_q, shape_body, shape_transform],
        outputs=[shape_pose],
        device=device or body_q.device,
    )


def launch_screen_bounds(camera_pose, shape_pose, shape_type, shape_scale, params: RenderParams, width: int, height: int,
                         shape_rect, shadow_box, *, device=None) -> None:  # fmt: skip
    """Culling bounds of every world (one thread per world): ``shape_rect`` (num_worlds, shapes) vec4
    pixel rows/columns per shape, ``shadow_box`` (num_worlds,) vec4 ground box [m]; see
    :func:`compute_screen_bounds`. Inputs as :func:`launch_render_worlds`."""
    wp.launch(
        compute_screen_bounds,
        dim=camera_pose.shape[0],
        inputs=[camera_pose, shape_pose, shape_type, shape_scale, params, int(width), int(height)],
        outputs=[shape_rect, shadow_box],
        device=device or camera_pose.device,
    )


RENDER_BLOCK_DIM = 64
"""Threads per block of :func:`render_worlds` (Warp's default is 256). Pixels of one image row do very different
work (sky, ground, a shape or several, a shadow ray): on an H200, 4096 worlds, 224 x 224, no shadows, 64 ran
543k-549k images/s against 442k-446k with 256 (128: 521k; 32: 543k); with shadows 369k-371k against 249k
(session 26, ``benchmarks/render_h200_session26.json``)."""


def mask_words(shape_count: int) -> int:
    """uint32 words per row or column of the pixel masks (:func:`compute_pixel_masks`)."""
    return max(1, (int(shape_count) + 31) // 32)


def allocate_bounds(num_worlds: int, shape_count: int, height: int, width: int, device) -> tuple:
    """Culling buffers for :func:`launch_render_worlds`: (shape_rect, shadow_box, row_mask, col_mask)."""
    words = mask_words(shape_count)
    return (wp.empty((num_worlds, max(shape_count, 1)), dtype=wp.vec4, device=device),
            wp.empty(num_worlds, dtype=wp.vec4, device=device),
            wp.zeros((num_worlds, height, words), dtype=wp.uint32, device=device),
            wp.zeros((num_worlds, width, words), dtype=wp.uint32, device=device))  # fmt: skip


def launch_render_worlds(
    camera_pose, shape_pose, shape_type, shape_scale, shape_color, params: RenderParams, image, hit_shape, *,
    bounds=None, device=None,
) -> None:  # fmt: skip
    """Render every world in one launch of dim (num_worlds, height, width).

    Inputs: ``camera_pose`` (num_worlds,) transforms, ``shape_pose`` (num_worlds, shapes) transforms,
    ``shape_type`` (shapes,) int32 Newton GeoType, ``shape_scale`` (shapes,) vec3 Newton scale [m],
    ``shape_color`` (shapes,) vec3 linear-RGB albedo, ``params``. Outputs: ``image`` (num_worlds, height,
    width) vec3 display RGB in [0, 1], ``hit_shape`` (num_worlds, height, width) int32 shape index or -1.
    With ``params.cull``, the culling bounds and pixel masks are computed first, into ``bounds`` (reused
    buffers from :func:`allocate_bounds`) if given, else into fresh arrays.
    """
    device = device or image.device
    n, height, width = image.shape
    if bounds is None:
        bounds = allocate_bounds(n, shape_pose.shape[1] if params.cull else 0, height, width, device)
    shape_rect, shadow_box, row_mask, col_mask = bounds
    if params.cull:
        if row_mask.shape[2] < mask_words(params.shape_count) or row_mask.shape[1] != height or col_mask.shape[1] != width:
            raise ValueError(f"pixel masks {row_mask.shape} / {col_mask.shape} do not fit {params.shape_count} shapes "
                             f"and {height} x {width} images")
        launch_screen_bounds(camera_pose, shape_pose, shape_type, shape_scale, params, width, height, shape_rect,
                             shadow_box, device=device)  # fmt: skip
        wp.launch(compute_pixel_masks, dim=(n, max(height, width)), inputs=[shape_rect, int(params.shape_count)],
                  outputs=[row_mask, col_mask], device=device)  # fmt: skip
    wp.launch(
        render_worlds,
        dim=image.shape,
        inputs=[camera_pose, shape_pose, shape_type, shape_scale, shape_color, params, row_mask, col_mask, shadow_box],
        outputs=[image, hit_shape],
        device=device,
        block_dim=RENDER_BLOCK_DIM,
    )
