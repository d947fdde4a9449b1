"""Physics stability metrics of the robot from MuJoCo's tyre contacts (../shared/reference/stability_metrics.md).

Every metric comes from the current contact forces of the four tyres (after ``mj_step`` or ``mj_forward``), so
it includes the dynamics: the net non-support force and moment at the centre of mass are exactly minus the
wheels' total contact force and moment (``m a_c = m g + F_wheels + F_ext``, ``dL_c/dt = M_wheels + M_ext``),
which is what the definitions' ``f_r = m g - m a_c + sum f_ext`` and ``n_r = sum n_ext - dL_c/dt`` are.

- Support polygon: each tyre in contact (normal force above ``min_force_n``) gives one support point, the
  normal-force weighted mean of its contact points; the polygon is their convex hull seen along gravity.
- **Static stability margin** (McGhee & Frank 1968), ``ssm_m`` in m: the smallest signed distance from the
  centre of mass, projected along gravity, to the polygon's edges. Positive inside (stable), 0 on an edge.
- **Force-angle stability margin** (Papadopoulos & Rey 1996): for each tip-over axis (polygon edge through
  the 3-D support points) the angle ``theta_i`` between the net force ``f*_i`` and the axis normal ``l_i``
  through the centre of mass. ``fasm_rad`` = min ``theta_i`` (rad, scale-free; about atan(half-track /
  CoM height) at rest on flat ground), ``fasm_nm`` = min ``theta_i |d_i| |f*_i|`` (N m, the form with the
  lever ``d_i``). Positive stable, 0 at the onset of tip-over, negative while tipping.
- **ZMP margin**, ``zmp_margin_m`` in m: the static margin of the zero-moment point on the support plane
  (normal against gravity, through the mean support point) instead of the centre of mass. Computed from the
  wheels' forces it is their centre of pressure, which never leaves the polygon: the margin falls to 0 as a
  wheel unloads.
- **Lateral load-transfer ratio**, ``ltr`` in [-1, 1]: ``(F_R - F_L) / (F_R + F_L)`` from the right and left
  tyres' normal forces; 0 balanced, +-1 when one side's wheels carry no load.

With fewer than two tyres in contact (airborne, or not yet settled) the margins are 0.0 and ``ltr`` 0.0 when no
tyre carries load: values are always finite (Gymnasium's env checker compares ``info`` for equality).

>>> meter = StabilityMeter(model)          # resolves geom/body ids once
>>> m = meter(data)                        # StabilityMetrics; meter.info(data) gives a dict of floats
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import mujoco
import numpy as np

from stability_nav.errors import ConfigError
from stability_nav.robot import RobotParams

#: Names in the generated world (``stability_nav.envs.world``): tyre geoms are ``tyre_<wheel>`` for the wheel
#: names of :meth:`RobotParams.wheel_positions_m`, and the robot's root body is ``base_link``.
TYRE_GEOM_PREFIX = "tyre_"
ROBOT_BODY = "base_link"


@dataclass(frozen=True)
class StabilityMetrics:
    """Stability of the robot at one instant (see the module docstring for definitions).

    Attributes:
        ssm_m: Static stability margin (m), positive = CoM inside the support polygon.
        fasm_rad: Force-angle stability margin as the smallest tip-over angle (rad), positive = stable.
        fasm_nm: Force-angle stability margin ``min theta_i |d_i| |f*_i|`` (N m), positive = stable.
        zmp_margin_m: Zero-moment-point margin (m), positive = ZMP inside the support polygon.
        ltr: Lateral load-transfer ratio ``(F_R - F_L) / (F_R + F_L)`` in [-1, 1].
        n_support: Tyres in contact (0-4).
    """

    ssm_m: float
    fasm_rad: float
    fasm_nm: float
    zmp_margin_m: float
    ltr: float
    n_support: int

    def as_dict(self) -> dict[str, float]:
        """All fields as plain floats (``n_support`` too), e.g. for a Gymnasium ``info``."""
        return {k: float(getattr(self, k)) for k in _METRIC_FIELDS}


#: Field names of :class:`StabilityMetrics`, in order.
_METRIC_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(StabilityMetrics))

Vec = tuple[float, float, float]


def _sub(a: Vec, b: Vec) -> Vec:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _dot(a: Vec, b: Vec) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _scale(a: Vec, k: float) -> Vec:
    return (a[0] * k, a[1] * k, a[2] * k)


def _norm(a: Vec) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


# Plain-float geometry on at most four support points: numpy's per-call overhead would dominate (the whole
# metric must stay well under 50 us so that an env can report it every step).


def _hull_ccw(pts: list[tuple[float, float]]) -> list[int]:
    """Indices of the convex hull of 2-D points, counter-clockwise (Andrew's monotone chain)."""
    order = sorted(range(len(pts)), key=lambda i: pts[i])

    def turn(o: int, a: int, b: int) -> float:
        (ox, oy), (ax, ay), (bx, by) = pts[o], pts[a], pts[b]
        return (ax - ox) * (by - oy) - (ay - oy) * (bx - ox)

    lower: list[int] = []
    upper: list[int] = []
    for seq, chain in ((order, lower), (order[::-1], upper)):
        for i in seq:
            while len(chain) >= 2 and turn(chain[-2], chain[-1], i) <= 0:
                chain.pop()
            chain.append(i)
    return lower[:-1] + upper[:-1]


def _polygon_margin(p: tuple[float, float], poly: list[tuple[float, float]]) -> float:
    """Smallest signed distance (positive inside) from 2-D point ``p`` to the edges of a CCW polygon."""
    best = math.inf
    for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1], strict=True):
        ex, ey = x1 - x0, y1 - y0
        best = min(best, (ex * (p[1] - y0) - ey * (p[0] - x0)) / math.hypot(ex, ey))
    return best


def _force_angle(points: list[Vec], com: Vec, f_r: Vec, n_r: Vec) -> tuple[float, float]:
    """Papadopoulos & Rey ``(min theta_i, min theta_i |d_i| |f*_i|)``; support points ordered clockwise from above.

    Per edge i (scalar code, see the module docstring for the symbols): ``l_i = P_i (p_{i+1} - p_c)``,
    ``f*_i = P_i f_r + (l^_i x (a^_i a^_i' n_r)) / |l_i|``, ``theta_i = sigma_i acos(f^*_i . l^_i)``,
    ``d_i = -l_i + (l_i . f^*_i) f^*_i``.
    """
    theta_min, beta_min = math.inf, math.inf
    cx, cy, cz = com
    fx, fy, fz = f_r
    for (x0, y0, z0), (x1, y1, z1) in zip(points, points[1:] + points[:1], strict=True):
        ax, ay, az = x1 - x0, y1 - y0, z1 - z0
        k = 1.0 / math.sqrt(ax * ax + ay * ay + az * az)
        ax, ay, az = ax * k, ay * k, az * k
        rx, ry, rz = x1 - cx, y1 - cy, z1 - cz
        k = ax * rx + ay * ry + az * rz
        lx, ly, lz = rx - k * ax, ry - k * ay, rz - k * az
        l_norm = math.sqrt(lx * lx + ly * ly + lz * lz)
        ux, uy, uz = lx / l_norm, ly / l_norm, lz / l_norm
        k = ax * fx + ay * fy + az * fz
        sx, sy, sz = fx - k * ax, fy - k * ay, fz - k * az  # P_i f_r
        k = (ax * n_r[0] + ay * n_r[1] + az * n_r[2]) / l_norm  # n_i = k |l_i| a^_i
        sx, sy, sz = sx + k * (uy * az - uz * ay), sy + k * (uz * ax - ux * az), sz + k * (ux * ay - uy * ax)
        f_norm = max(math.sqrt(sx * sx + sy * sy + sz * sz), 1e-12)
        hx, hy, hz = sx / f_norm, sy / f_norm, sz / f_norm
        sigma = 1.0 if (uy * hz - uz * hy) * ax + (uz * hx - ux * hz) * ay + (ux * hy - uy * hx) * az < 0 else -1.0
        cos_t = ux * hx + uy * hy + uz * hz
        theta = sigma * math.acos(max(-1.0, min(1.0, cos_t)))
        k = lx * hx + ly * hy + lz * hz
        d = math.sqrt((k * hx - lx) ** 2 + (k * hy - ly) ** 2 + (k * hz - lz) ** 2)
        theta_min = min(theta_min, theta)
        beta_min = min(beta_min, theta * d * f_norm)
    return theta_min, beta_min


def _gravity_frame(g: Vec) -> tuple[Vec, Vec, Vec]:
    """``(up, e1, e2)`` for gravity ``g``: ``up = -g / |g|`` and ``(e1, e2, up)`` right-handed."""
    up = _scale(g, -1.0 / _norm(g))
    e1 = _cross(up, (0.0, 1.0, 0.0) if abs(up[0]) > 0.9 else (1.0, 0.0, 0.0))
    e1 = _scale(e1, 1.0 / _norm(e1))
    return up, e1, _cross(up, e1)


class StabilityMeter:
    """Computes :class:`StabilityMetrics` of the robot in a model built by ``stability_nav.envs.world``.

    Args:
        model: The compiled world.
        robot: Robot parameters (wheel names and which side each wheel is on).
        min_force_n: Normal force (N) above which a tyre counts as supporting.

    Raises:
        ConfigError: The model has no ``base_link`` body or lacks a tyre geom.
    """

    def __init__(self, model: mujoco.MjModel, robot: RobotParams | None = None, min_force_n: float = 1e-3) -> None:
        robot = robot or RobotParams()
        self.model = model
        self.min_force_n = float(min_force_n)
        self._body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, ROBOT_BODY)
        if self._body < 0:
            raise ConfigError(f"Model has no body {ROBOT_BODY!r}; build it with stability_nav.envs.world.")
        wheels = robot.wheel_positions_m()
        wheel_of_geom = [-1] * model.ngeom
        for k, (name, _x, _y, _z) in enumerate(wheels):
            gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, TYRE_GEOM_PREFIX + name)
            if gid < 0:
                raise ConfigError(
                    f"Model has no tyre geom {TYRE_GEOM_PREFIX + name!r} for wheel {name!r}; build it with "
                    "stability_nav.envs.world from the same RobotParams."
                )
            wheel_of_geom[gid] = k
        self._wheel_of_geom = wheel_of_geom
        self._right_idx = [k for k, (_n, _x, y, _z) in enumerate(wheels) if y < 0]
        self._n_wheels = len(wheels)
        self._f6 = np.zeros(6)
        self._gravity_frame: tuple[Vec, tuple[Vec, Vec, Vec]] | None = None

    def _wheel_forces(self, data: mujoco.MjData) -> tuple[list[float], list[Vec], list[Vec]]:
        """Per wheel: normal force (N), world force on the robot (N), normal-force weighted contact point sum."""
        n_w = self._n_wheels
        normal, force, weighted = [0.0] * n_w, [(0.0, 0.0, 0.0)] * n_w, [(0.0, 0.0, 0.0)] * n_w
        ncon = data.ncon
        if ncon == 0:
            return normal, force, weighted
        contact = data.contact
        wog = self._wheel_of_geom
        geom, pos, frame = contact.geom.tolist(), contact.pos.tolist(), contact.frame.tolist()
        f6 = self._f6
        for i, (g1, g2) in enumerate(geom):
            w = wog[g2]
            sign = 1.0  # the force is geom1's on geom2 (normal geom1 -> geom2): flip it when the tyre is geom1
            if w < 0:
                w, sign = wog[g1], -1.0
                if w < 0:
                    continue
            mujoco.mj_contactForce(self.model, data, i, f6)
            fn, ft1, ft2 = f6[:3].tolist()
            fr, (px, py, pz) = frame[i], pos[i]
            f, q = force[w], weighted[w]
            force[w] = (
                f[0] + sign * (fr[0] * fn + fr[3] * ft1 + fr[6] * ft2),
                f[1] + sign * (fr[1] * fn + fr[4] * ft1 + fr[7] * ft2),
                f[2] + sign * (fr[2] * fn + fr[5] * ft1 + fr[8] * ft2),
            )
            weighted[w] = (q[0] + fn * px, q[1] + fn * py, q[2] + fn * pz)
            normal[w] += fn
        return normal, force, weighted

    def __call__(self, data: mujoco.MjData) -> StabilityMetrics:
        normal, force, weighted = self._wheel_forces(data)
        f_sum = normal[0] + normal[1] + normal[2] + normal[3] if self._n_wheels == 4 else sum(normal)
        f_right = sum([normal[k] for k in self._right_idx])
        ltr = 0.0 if f_sum <= 0 else (2.0 * f_right - f_sum) / f_sum
        support = [k for k in range(self._n_wheels) if normal[k] > self.min_force_n]
        if len(support) < 2:
            return StabilityMetrics(0.0, 0.0, 0.0, 0.0, ltr, len(support))
        pts = [_scale(weighted[k], 1.0 / normal[k]) for k in support]
        forces = [force[k] for k in support]
        com: Vec = tuple(data.subtree_com[self._body].tolist())
        up, e1, e2 = self._frame()
        flat = [(_dot(p, e1), _dot(p, e2)) for p in pts]
        hull = _hull_ccw(flat)
        if len(hull) < 2:  # coincident support points
            return StabilityMetrics(0.0, 0.0, 0.0, 0.0, ltr, len(support))
        poly = [flat[k] for k in hull]
        ssm = _polygon_margin((_dot(com, e1), _dot(com, e2)), poly)
        n = len(pts)
        ox, oy, oz = (sum(p[0] for p in pts) / n, sum(p[1] for p in pts) / n, sum(p[2] for p in pts) / n)
        cx, cy, cz = com
        fwx = fwy = fwz = mcx = mcy = mcz = mox = moy = moz = 0.0
        for (px, py, pz), (fx, fy, fz) in zip(pts, forces, strict=True):
            fwx, fwy, fwz = fwx + fx, fwy + fy, fwz + fz
            rx, ry, rz = px - cx, py - cy, pz - cz  # moment about the CoM
            mcx, mcy, mcz = mcx + ry * fz - rz * fy, mcy + rz * fx - rx * fz, mcz + rx * fy - ry * fx
            rx, ry, rz = px - ox, py - oy, pz - oz  # moment about the support-plane origin
            mox, moy, moz = mox + ry * fz - rz * fy, moy + rz * fx - rx * fz, moz + rx * fy - ry * fx
        origin, f_wheels, m_c, m_o = (ox, oy, oz), (fwx, fwy, fwz), (mcx, mcy, mcz), (mox, moy, moz)
        f_r, n_r = _scale(f_wheels, -1.0), _scale(m_c, -1.0)  # net non-support force and moment at the CoM
        fasm_rad, fasm_nm = _force_angle([pts[k] for k in reversed(hull)], com, f_r, n_r)
        denom = _dot(up, f_r)  # f_gi = m (g - c'') = f_r when only the wheels touch
        if abs(denom) > 1e-9:
            zmp = _sub(origin, _scale(_cross(up, m_o), 1.0 / denom))  # M_O = -m_o about the plane origin
            zmp_margin = _polygon_margin((_dot(zmp, e1), _dot(zmp, e2)), poly)
        else:
            zmp_margin = 0.0
        return StabilityMetrics(ssm, fasm_rad, fasm_nm, zmp_margin, ltr, len(support))

    def _frame(self) -> tuple[Vec, Vec, Vec]:
        """``(up, e1, e2)``: unit vector against gravity and a right-handed basis of the plane normal to it."""
        g = tuple(self.model.opt.gravity.tolist())
        if self._gravity_frame is None or self._gravity_frame[0] != g:
            self._gravity_frame = (g, _gravity_frame(g))
        return self._gravity_frame[1]

    def info(self, data: mujoco.MjData) -> dict[str, float]:
        """:meth:`__call__` as a dict of floats."""
        return self(data).as_dict()


def stability_metrics(model: mujoco.MjModel, data: mujoco.MjData, robot: RobotParams | None = None) -> StabilityMetrics:
    """One-off :class:`StabilityMetrics` (builds a :class:`StabilityMeter`; keep one for repeated calls)."""
    return StabilityMeter(model, robot)(data)
