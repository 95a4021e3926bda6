"""One contact per touching surface feature between a sphere and a height field.

MuJoCo C collides a convex geom with a height field prism by prism (``mjc_ConvexHField``) and
keeps one contact per prism within the margin. A foot sphere resting on a smooth slope is at
distance ≈ 0 from every prism that shares the vertex or edge under it, so it gets 2–4 nearly
identical contacts where a plane gives one — and the constraint solver pays for each
(``benchmarks/results/ground_representation.md``: 9.4 foot contacts per step on hills vs 2.3 on
the plane, with all other geoms off the ground).

:func:`sphere_hfield` computes the exact closest points between the sphere and the height
field's triangulated top surface (MuJoCo's two triangles per cell, the diagonal from node
``(c, r)`` to ``(c + 1, r + 1)``) and reports

* one contact per triangle whose closest point lies inside its face (a sphere in a valley
  touches both sides: two contacts, as it should), and
* when no face is touched, the single nearest edge or vertex (a ridge or a peak: one contact).

The other convex geoms (capsules, boxes, cylinders, ellipsoids, meshes) keep MuJoCo's own
function, behind an exact guard: where a geom's bounding box, turned into the field's frame, is
more than the margin above the highest node of the cells under it, no prism can be within the
margin, and the guard answers "no contact" without MuJoCo's prism-by-prism search (a leg segment
above hills costs that search every step; the contacts are MuJoCo's, tested equal).

Distances, normals and contact points are those of the exact geometry, so a sphere on a
height field with a planar patch gets the very contact a plane would give it (tested). Where the
sphere's centre is below the surface or outside the field, MuJoCo's own function answers.

:func:`install` writes the function into MuJoCo's collision table (``mjCOLLISIONFUNC``, exported
by ``libmujoco`` for this purpose), for the whole process: every sphere–height-field pair of every
model, also inside ``mujoco.rollout``'s threads (the function is compiled by numba, holds no
Python state and allocates nothing). :func:`uninstall` puts MuJoCo's function back.
"""

from __future__ import annotations

import ctypes
import os
import threading

import mujoco
import numba
import numpy as np
from numba import types
from numba.extending import intrinsic

__all__ = ["MODES", "install", "installed", "sphere_hfield", "uninstall", "use"]

MODES = ("closest", "mujoco")

_PROTO = ctypes.CFUNCTYPE(
    ctypes.c_int, ctypes.c_ssize_t, ctypes.c_ssize_t, ctypes.c_ssize_t, ctypes.c_int, ctypes.c_int,
    ctypes.c_double,
)  # fmt: skip  # mjfCollision, pointers passed as integers (same ABI)
_NGEOM = mujoco.mjtGeom.mjNGEOMTYPES.value
_HFIELD = mujoco.mjtGeom.mjGEOM_HFIELD.value
_SPHERE = mujoco.mjtGeom.mjGEOM_SPHERE.value
_SLOT = _HFIELD * _NGEOM + _SPHERE  # the table is indexed [type1][type2] with type1 <= type2
_PRECONTACT = 10  # doubles in mjPreContact: dist, pos[3], normal[3], tangent[3]


def _library() -> ctypes.CDLL:
    folder = os.path.dirname(mujoco.__file__)
    name = next(f for f in sorted(os.listdir(folder)) if f.startswith("libmujoco.so"))
    return ctypes.CDLL(os.path.join(folder, name))  # the copy the bindings already loaded


_LIB = _library()
_TABLE = (ctypes.c_void_p * (_NGEOM * _NGEOM)).in_dll(_LIB, "mjCOLLISIONFUNC")
_MUJOCO_FUNCTION = _TABLE[_SLOT]  # MuJoCo's own sphere–hfield function (never changes)
_mujoco_sphere_hfield = _PROTO(_MUJOCO_FUNCTION)


def _field_offset(struct_address: int, array: np.ndarray, limit: int = 1 << 20) -> int:
    """Byte offset of the pointer field that holds ``array`` in the struct at ``struct_address``.

    MuJoCo lays its arrays out in declaration order, so empty arrays declared just before a field
    share its address; the field is the last of a run of equal pointers. The scan stops there and
    never reads past it.
    """
    target = array.ctypes.data
    found = -1
    for offset in range(0, limit, 8):
        if ctypes.c_size_t.from_address(struct_address + offset).value == target:
            found = offset
        elif found >= 0:
            return found
    raise RuntimeError("pointer field not found in the MuJoCo struct")


def _offsets() -> dict[str, int]:
    # a probe model in which every array the function reads is non-empty
    m = mujoco.MjModel.from_xml_string(
        '<mujoco><asset><hfield name="h" nrow="3" ncol="3" size="1 1 .1 .1"/></asset><worldbody>'
        '<geom type="hfield" hfield="h"/><body><freejoint/><geom size=".1"/></body></worldbody>'
        "</mujoco>"
    )
    d = mujoco.MjData(m)
    out = {n: _field_offset(m._address, getattr(m, n)) for n in (
        "geom_dataid", "geom_size", "geom_aabb", "hfield_size", "hfield_nrow", "hfield_ncol",
        "hfield_adr",
        "hfield_data")}  # fmt: skip
    out.update({n: _field_offset(d._address, getattr(d, n)) for n in ("geom_xpos", "geom_xmat")})
    return out


_OFF = _offsets()
_M_DATAID, _M_SIZE = _OFF["geom_dataid"] // 8, _OFF["geom_size"] // 8
_M_HSIZE, _M_NROW, _M_NCOL = (
    _OFF["hfield_size"] // 8,
    _OFF["hfield_nrow"] // 8,
    _OFF["hfield_ncol"] // 8,
)
_M_ADR, _M_HDATA = _OFF["hfield_adr"] // 8, _OFF["hfield_data"] // 8
_D_XPOS, _D_XMAT = _OFF["geom_xpos"] // 8, _OFF["geom_xmat"] // 8
_M_AABB = _OFF["geom_aabb"] // 8


def _pointer_to(dtype):
    @intrinsic
    def cast(typingctx, address):
        sig = types.CPointer(dtype)(types.intp)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

        return sig, codegen

    return cast


_f8 = _pointer_to(types.float64)
_f4 = _pointer_to(types.float32)
_i4 = _pointer_to(types.int32)
_i8 = _pointer_to(types.intp)


@numba.njit(cache=True, inline="always")
def _sub(u, v):
    return (u[0] - v[0], u[1] - v[1], u[2] - v[2])


@numba.njit(cache=True, inline="always")
def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


@numba.njit(cache=True, inline="always")
def _axpy(u, s, v):  # u + s * v
    return (u[0] + s * v[0], u[1] + s * v[1], u[2] + s * v[2])


@numba.njit(cache=True)
def _closest_on_triangle(p, a, b, c):
    """Closest point of triangle abc to p and whether it is inside the face (Ericson, 5.1.5).
    Tuples only: nothing is allocated (this runs inside MuJoCo's collision threads)."""
    ab, ac, ap = _sub(b, a), _sub(c, a), _sub(p, a)
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return a, False
    bp = _sub(p, b)
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return b, False
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        return _axpy(a, d1 / (d1 - d3), ab), False
    cp = _sub(p, c)
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return c, False
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        return _axpy(a, d2 / (d2 - d6), ac), False
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        return _axpy(b, (d4 - d3) / ((d4 - d3) + (d5 - d6)), _sub(c, b)), False
    denom = 1.0 / (va + vb + vc)
    return _axpy(_axpy(a, vb * denom, ab), vc * denom, ac), True


@numba.njit(cache=True)
def _write(out, k, dist, q, p):
    """Contact k: distance, midpoint between the surfaces, normal from the field to the sphere."""
    gap = _sub(p, q)
    inv = 1.0 / np.sqrt(_dot(gap, gap))
    for i in range(3):
        out[k, 4 + i] = gap[i] * inv
        out[k, 1 + i] = q[i] + gap[i] * inv * (0.5 * dist)
        out[k, 7 + i] = 0.0
    out[k, 0] = dist


_MAX_TRIANGLES = 128  # the fast path's search area: a foot-sized sphere spans 2–8 triangles


@numba.njit(cache=True)
def _collide(hsize, nrow, ncol, data, radius, p, margin, out):
    """Contacts of a sphere (centre ``p`` in the field's frame) with the field's surface, written
    to ``out [n, 10]`` in the field's frame. Returns n, or -1 where MuJoCo should answer."""
    sx, sy, sz = hsize[0], hsize[1], hsize[2]
    dx, dy = 2.0 * sx / (ncol - 1), 2.0 * sy / (nrow - 1)
    reach = radius + max(margin, 0.0)
    if abs(p[0]) > sx - reach or abs(p[1]) > sy - reach:
        return -1  # near or past the field's edge, where the side walls count
    c0 = max(int(np.floor((p[0] - reach + sx) / dx)), 0)
    c1 = min(int(np.floor((p[0] + reach + sx) / dx)), ncol - 2)
    r0 = max(int(np.floor((p[1] - reach + sy) / dy)), 0)
    r1 = min(int(np.floor((p[1] + reach + sy) / dy)), nrow - 2)
    # the surface under the centre: a centre below it is deep penetration, MuJoCo's case
    u, v = (p[0] + sx) / dx, (p[1] + sy) / dy
    ci, ri = min(int(u), ncol - 2), min(int(v), nrow - 2)
    fx, fy = u - ci, v - ri
    h00, h10 = data[ri * ncol + ci] * sz, data[ri * ncol + ci + 1] * sz
    h01, h11 = data[(ri + 1) * ncol + ci] * sz, data[(ri + 1) * ncol + ci + 1] * sz
    if fx >= fy:
        under = h00 + fx * (h10 - h00) + fy * (h11 - h10)
    else:
        under = h00 + fy * (h01 - h00) + fx * (h11 - h01)
    if p[2] <= under:
        return -1
    ncell = c1 - c0 + 1
    ntri = 2 * (r1 - r0 + 1) * ncell
    if ntri > _MAX_TRIANGLES:
        return -1  # a sphere large against the grid: MuJoCo's prism-by-prism search
    cand = np.empty((ntri, 5))  # per triangle: closest point, distance, inside the face
    for k in range(ntri):
        r, cc, t = r0 + k // (2 * ncell), c0 + (k // 2) % ncell, k % 2
        x0, y0 = -sx + cc * dx, -sy + r * dy
        a = (x0, y0, data[r * ncol + cc] * sz)
        c = (x0 + dx, y0 + dy, data[(r + 1) * ncol + cc + 1] * sz)
        if t == 0:  # (c, r), (c + 1, r), (c + 1, r + 1)
            b = (x0 + dx, y0, data[r * ncol + cc + 1] * sz)
        else:  # (c, r), (c, r + 1), (c + 1, r + 1)
            b = (x0, y0 + dy, data[(r + 1) * ncol + cc] * sz)
        q, face = _closest_on_triangle(p, a, b, c)
        gap = _sub(p, q)
        cand[k, 0], cand[k, 1], cand[k, 2] = q
        cand[k, 3] = np.sqrt(_dot(gap, gap)) - radius
        cand[k, 4] = 1.0 if face else 0.0
    n = 0
    eps = 1e-9
    for k in range(ntri):
        if cand[k, 3] >= margin or n == out.shape[0]:
            continue
        q = (cand[k, 0], cand[k, 1], cand[k, 2])
        keep = cand[k, 4] > 0.0
        if not keep:
            # An edge or vertex point is a contact only where it is a local minimum of the
            # distance: the closest point of every triangle that holds it (the surface is a graph
            # over xy, so "holds" is a test in xy). The first of those triangles reports it.
            keep = True
            for j in range(ntri):
                if j == k:
                    continue
                r, cc, t = r0 + j // (2 * ncell), c0 + (j // 2) % ncell, j % 2
                fx, fy = (q[0] + sx) / dx - cc, (q[1] + sy) / dy - r
                inside = -eps <= fx <= 1 + eps and -eps <= fy <= 1 + eps
                inside = inside and ((fx - fy >= -eps) if t == 0 else (fy - fx >= -eps))
                if not inside:
                    continue
                other = (cand[j, 0], cand[j, 1], cand[j, 2])
                g = _sub(other, q)
                if _dot(g, g) > eps * eps or j < k:
                    keep = False  # a neighbour gets nearer, or already reported this point
                    break
        if keep:
            _write(out, n, cand[k, 3], q, p)
            n += 1
    return n


_MAX_CONTACTS = 50  # mjMAXCONPAIR: the room MuJoCo gives one geom pair


#: mjfCollision: (const mjModel*, mjData*, mjPreContact*, int g1, int g2, mjtNum margin) -> int
_SIGNATURE = types.int32(
    types.intp, types.intp, types.intp, types.int32, types.int32, types.float64
)


@numba.njit
def _field(mp, g1):
    """Height field geom g1's size, grid and elevation data, read from the mjModel at ``mp``."""
    h = _i4(mp[_M_DATAID])[g1]
    hsize = numba.carray(_f8(mp[_M_HSIZE]), (4 * (h + 1),))[4 * h : 4 * h + 4]
    nrow, ncol = _i4(mp[_M_NROW])[h], _i4(mp[_M_NCOL])[h]
    adr = _i4(mp[_M_ADR])[h]
    return hsize, nrow, ncol, numba.carray(_f4(mp[_M_HDATA]), (adr + nrow * ncol,))[adr:]


@numba.cfunc(_SIGNATURE)
def _sphere_hfield_cfunc(m, d, con, g1, g2, margin):
    mp, dp = _i8(m), _i8(d)
    hsize, nrow, ncol, data = _field(mp, g1)
    radius = _f8(mp[_M_SIZE])[3 * g2]
    xpos = numba.carray(_f8(dp[_D_XPOS]), (3 * (max(g1, g2) + 1),))
    R = numba.carray(_f8(dp[_D_XMAT]), (9 * (g1 + 1),))[9 * g1 :]
    # the sphere's centre in the field's frame: R^T (x_sphere - x_field)
    x, y, z = (
        xpos[3 * g2] - xpos[3 * g1],
        xpos[3 * g2 + 1] - xpos[3 * g1 + 1],
        xpos[3 * g2 + 2] - xpos[3 * g1 + 2],
    )
    p = (R[0] * x + R[3] * y + R[6] * z, R[1] * x + R[4] * y + R[7] * z,
         R[2] * x + R[5] * y + R[8] * z)  # fmt: skip
    out = numba.carray(_f8(con), (_MAX_CONTACTS, _PRECONTACT))
    n = _collide(hsize, nrow, ncol, data, radius, p, margin, out)
    if n < 0:
        return _mujoco_sphere_hfield(m, d, con, g1, g2, margin)
    for k in range(n):  # back to the world frame: x_field + R v
        for col in (1, 4):
            x, y, z = out[k, col], out[k, col + 1], out[k, col + 2]
            shift = col == 1
            for i in range(3):
                out[k, col + i] = R[3 * i] * x + R[3 * i + 1] * y + R[3 * i + 2] * z + (
                    xpos[3 * g1 + i] if shift else 0.0)  # fmt: skip
    return n


@numba.njit(cache=True)
def _above_the_field(hsize, nrow, ncol, data, R, xpos, xmat, aabb, g1, g2, margin):
    """Whether geom g2 is entirely more than ``margin`` above the highest node of the cells under
    it: then no prism is within the margin, and MuJoCo's search would return no contact."""
    sx, sy, sz = hsize[0], hsize[1], hsize[2]
    # the geom's bounding box (its local AABB, oriented) in the field's frame
    Rg = xmat[9 * g2 : 9 * g2 + 9]
    a = aabb[6 * g2 : 6 * g2 + 6]
    # world offset of the box centre from the field: x_g + R_g c_local - x_field
    wx = xpos[3 * g2] - xpos[3 * g1] + Rg[0] * a[0] + Rg[1] * a[1] + Rg[2] * a[2]
    wy = xpos[3 * g2 + 1] - xpos[3 * g1 + 1] + Rg[3] * a[0] + Rg[4] * a[1] + Rg[5] * a[2]
    wz = xpos[3 * g2 + 2] - xpos[3 * g1 + 2] + Rg[6] * a[0] + Rg[7] * a[1] + Rg[8] * a[2]
    c = (R[0] * wx + R[3] * wy + R[6] * wz, R[1] * wx + R[4] * wy + R[7] * wz,
         R[2] * wx + R[5] * wy + R[8] * wz)  # fmt: skip
    hx = hy = hz = 0.0
    for j in range(3):  # |R_hᵀ R_g| h_local
        hx += abs(R[0] * Rg[j] + R[3] * Rg[3 + j] + R[6] * Rg[6 + j]) * a[3 + j]
        hy += abs(R[1] * Rg[j] + R[4] * Rg[3 + j] + R[7] * Rg[6 + j]) * a[3 + j]
        hz += abs(R[2] * Rg[j] + R[5] * Rg[3 + j] + R[8] * Rg[6 + j]) * a[3 + j]
    half = (hx, hy, hz)
    bottom = c[2] - half[2]
    if bottom - max(margin, 0.0) > sz:
        return True  # above the field's top
    dx, dy = 2.0 * sx / (ncol - 1), 2.0 * sy / (nrow - 1)
    c0 = max(int(np.floor((c[0] - half[0] + sx) / dx)), 0)
    c1 = min(int(np.floor((c[0] + half[0] + sx) / dx)) + 1, ncol - 1)
    r0 = max(int(np.floor((c[1] - half[1] + sy) / dy)), 0)
    r1 = min(int(np.floor((c[1] + half[1] + sy) / dy)) + 1, nrow - 1)
    if c0 > c1 or r0 > r1:
        return False  # off the field: MuJoCo decides
    if (c1 - c0 + 1) * (r1 - r0 + 1) > 4096:
        return False  # a geom large against the grid: not worth the scan
    top = 0.0
    for r in range(r0, r1 + 1):
        for cc in range(c0, c1 + 1):
            top = max(top, data[r * ncol + cc] * sz)
    return bottom - max(margin, 0.0) > top


def _make_guard(mujoco_function):
    """A table entry for (height field, convex geom): MuJoCo's own function, skipped where the
    geom is above the ground under it (same contacts, none of the prism-by-prism search)."""

    @numba.cfunc(_SIGNATURE)
    def guard(m, d, con, g1, g2, margin):
        mp, dp = _i8(m), _i8(d)
        hsize, nrow, ncol, data = _field(mp, g1)
        g = max(g1, g2) + 1
        xpos = numba.carray(_f8(dp[_D_XPOS]), (3 * g,))
        xmat = numba.carray(_f8(dp[_D_XMAT]), (9 * g,))
        aabb = numba.carray(_f8(mp[_M_AABB]), (6 * g,))
        R = xmat[9 * g1 : 9 * g1 + 9]
        if _above_the_field(hsize, nrow, ncol, data, R, xpos, xmat, aabb, g1, g2, margin):
            return 0
        return mujoco_function(m, d, con, g1, g2, margin)

    return guard


#: the convex types whose height-field search the guard shortcuts (spheres: _sphere_hfield_cfunc)
_GUARDED = [t.value for t in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_ELLIPSOID,
            mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_MESH)]  # fmt: skip
_MUJOCO_GUARDED = {t: _TABLE[_HFIELD * _NGEOM + t] for t in _GUARDED}
# one guard per distinct MuJoCo function (MuJoCo 4.1: mjc_ConvexHField for all five), so one compile
_GUARD_OF = {f: _make_guard(_PROTO(f)) for f in set(_MUJOCO_GUARDED.values()) if f}
_GUARDS = {t: _GUARD_OF[f] for t, f in _MUJOCO_GUARDED.items() if f}


_lock = threading.Lock()
_requested: str | None = None  # the mode this process's envs asked for (use())


def sphere_hfield(
    m: mujoco.MjModel, d: mujoco.MjData, g1: int, g2: int, margin: float = 0.0, *,
    which: str = "closest",
) -> np.ndarray:  # fmt: skip
    """The contacts (``[n, 10]``: dist, pos, normal, tangent) of height-field geom ``g1`` and
    sphere geom ``g2`` at ``d``'s current geom poses, by this module's function (``"closest"``)
    or by MuJoCo's (``"mujoco"``). For tests and inspection; physics calls the table entry."""
    out = np.zeros((_MAX_CONTACTS, _PRECONTACT))
    fn = _PROTO(_sphere_hfield_cfunc.address) if which == "closest" else _mujoco_sphere_hfield
    n = fn(m._address, d._address, out.ctypes.data, g1, g2, margin)
    return out[:n].copy()


def _set_table(ours: bool) -> None:
    _TABLE[_SLOT] = _sphere_hfield_cfunc.address if ours else _MUJOCO_FUNCTION
    for t, guard in _GUARDS.items():
        _TABLE[_HFIELD * _NGEOM + t] = guard.address if ours else _MUJOCO_GUARDED[t]


def install() -> None:
    """Makes MuJoCo use :func:`sphere_hfield`'s contacts for every sphere–height-field pair in
    this process (idempotent)."""
    global _requested
    with _lock:
        _set_table(True)
        _requested = None


def uninstall() -> None:
    """Gives MuJoCo its own sphere–height-field function back (idempotent); forgets what envs
    asked for with :func:`use`."""
    global _requested
    with _lock:
        _set_table(False)
        _requested = None


def use(mode: str) -> None:
    """What an env on a height field calls (``LocomotionConfig.hfield_contacts``): sets the
    process-wide table to ``mode`` (``"closest"`` or ``"mujoco"``). Two envs of one process that
    ask for different modes would silently share one; the second gets an error instead."""
    global _requested
    if mode not in MODES:
        raise ValueError(f"hfield_contacts must be one of {MODES}, got {mode!r}")
    with _lock:
        if _requested is not None and _requested != mode:
            raise ValueError(
                f"LocomotionConfig.hfield_contacts={mode!r}, but an env of this process already "
                f"uses {_requested!r}: MuJoCo's collision table is process-wide. Build envs "
                "with different modes in separate processes (or call "
                "envs.terrain.sphere_contact.uninstall() once the first is gone)."
            )
        _set_table(mode == "closest")
        _requested = mode


def installed() -> bool:
    """Whether the table holds this module's function."""
    return _TABLE[_SLOT] == _sphere_hfield_cfunc.address
