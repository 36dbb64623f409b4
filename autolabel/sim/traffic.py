"""Lane platoons: vehicles (the ego among them) and cyclists following each other along a lane.

Each lane is integrated with the Intelligent Driver Model (Treiber et al. 2000): a driver
accelerates towards its cruise speed, keeps a time gap to the vehicle ahead and brakes for red
lights and zebra crossings (stop lines), so queues form, leaders slow followers and nobody
drives through anybody. Drivers slow down in curves (lateral acceleration limit) and before
turning off the lane into a side street, after which they follow their own turn path.

Lane coordinate u = direction * s increases along the lane's direction of travel.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from autolabel.sim.layout import Path2D
from autolabel.sim.motion import Trajectory, turn_path

VEHICLE_LATERAL_M = 0.3
"""Vehicles drive a little left of the lane centre, cyclists 1.25 m right of it (their own platoon,
which vehicles pass): room for a van beside a bicycle in a 3.3 m lane."""
CYCLIST_LATERAL_M = -1.25
_IDM_MIN_GAP_M = 2.0
_IDM_DELTA = 4.0
_HARD_BRAKE = 8.0
_TURN_SPEED = 5.0


@dataclass(frozen=True)
class LaneMember:
    """One road user in a lane. u_start: lane coordinate of its centre at frame 0; length: metres;
    cruise: desired speed m/s (0 = waits); lateral: extra offset from the lane centre (cyclists
    keep right); turn: optional (u, radius, angle) to leave the lane on an arc at lane coordinate u;
    time_gap_s: the headway the driver keeps (city drivers keep 1-2 s)."""

    key: int
    u_start: float
    length: float
    cruise: float
    start_speed: float
    lateral: float = 0.0
    turn: tuple[float, float, float] | None = None
    max_accel: float = 1.5
    comfortable_decel: float = 2.5
    time_gap_s: float = 1.5


@dataclass(frozen=True)
class StopLine:
    """A red light or a zebra crossing: traffic stops before lane coordinate ``u`` during
    frames [first, last)."""

    u: float
    first: int
    last: int


def simulate_lane(road: Path2D, direction: int, lane_lateral: float, members: Sequence[LaneMember],
                  stop_lines: Sequence[StopLine], n_frames: int, frame_period_s: float,
                  lateral_accel: float) -> dict[int, Trajectory]:
    """World trajectories of every member of one lane, keyed by ``LaneMember.key``."""
    n = len(members)
    u = np.array([m.u_start for m in members], np.float64)
    v = np.array([m.start_speed for m in members], np.float64)
    length = np.array([m.length for m in members])
    turn_u = np.array([m.turn[0] if m.turn else np.inf for m in members])
    turn_radius = np.array([m.turn[1] if m.turn else 0.0 for m in members])
    exited_at = np.full(n, -1)
    after_turn = np.zeros(n)  # metres driven on the turn path
    u_hist, turn_hist, dist_hist = np.zeros((n_frames, n)), np.zeros((n_frames, n)), np.zeros((n_frames, n))
    travelled = np.zeros(n)
    dt = frame_period_s
    for frame in range(n_frames):
        u_hist[frame], turn_hist[frame], dist_hist[frame] = u, after_turn, travelled
        accel = np.zeros(n)
        in_lane = exited_at < 0
        # A vehicle turning off still blocks the lane until its arc has taken it clear of it.
        blocking = in_lane | (after_turn < length + turn_radius)
        position = np.where(in_lane, u, turn_u + 0.5 * after_turn)
        order = np.flatnonzero(blocking)[np.argsort(position[blocking], kind="stable")]
        for rank, i in enumerate(order):
            if not in_lane[i]:
                continue
            m = members[i]
            desired = _desired_speed(road, direction, m, u[i], v[i], lateral_accel)
            gap, lead_speed = np.inf, 0.0
            if rank + 1 < len(order):
                j = order[rank + 1]
                gap = position[j] - u[i] - (length[i] + length[j]) / 2
                lead_speed = v[j] if in_lane[j] else 0.5 * v[j]
            for line in stop_lines:
                ahead = line.u - (u[i] + length[i] / 2)
                committed = ahead < v[i] ** 2 / (2 * _HARD_BRAKE) + 0.5  # too close to stop: drive on
                if line.first <= frame < line.last and 0 < ahead < gap and not committed:
                    gap, lead_speed = ahead + _IDM_MIN_GAP_M * 0.5, 0.0
            accel[i] = _idm(v[i], desired, gap, lead_speed, m.max_accel, m.comfortable_decel, m.time_gap_s)
        for i in np.flatnonzero(exited_at >= 0):
            accel[i] = _idm(v[i], min(members[i].cruise, _TURN_SPEED * 1.6), np.inf, 0.0,
                            members[i].max_accel, members[i].comfortable_decel, members[i].time_gap_s)
        v = np.maximum(0.0, v + accel * dt)
        step = v * dt
        travelled = travelled + step
        lane = exited_at < 0
        u = np.where(lane, u + step, u)
        after_turn = np.where(lane, after_turn, after_turn + step)
        for i in np.flatnonzero(lane):
            turn = members[i].turn
            if turn is not None and u[i] >= turn[0]:
                exited_at[i] = frame + 1
                after_turn[i] = u[i] - turn[0]
                u[i] = turn[0]
    return {m.key: _trajectory(road, direction, lane_lateral, m, u_hist[:, i], turn_hist[:, i],
                               exited_at[i], dist_hist[:, i]) for i, m in enumerate(members)}


def _desired_speed(road: Path2D, direction: int, member: LaneMember, u: float, v: float,
                   lateral_accel: float) -> float:
    """Cruise speed, capped by the curvature ahead (v^2 k <= lateral_accel) and before a turn."""
    desired = member.cruise
    lookahead = u + np.array([0.0, 0.5, 1.0, 2.0, 3.0]) * max(v, 3.0)
    curvature = float(np.abs(road.curvature_at(direction * lookahead)).max())
    if curvature > 1e-4:
        desired = min(desired, float(np.sqrt(lateral_accel / curvature)))
    if member.turn is not None and 0 <= member.turn[0] - u < 30.0:
        desired = min(desired, _TURN_SPEED)
    return desired


def _idm(v: float, desired: float, gap: float, lead_speed: float, a_max: float, b: float,
         time_gap_s: float) -> float:
    """Intelligent Driver Model acceleration (m/s^2)."""
    if desired < 0.1:
        free = -b if v > 0.05 else -v / 0.1
    else:
        free = a_max * (1 - (v / desired) ** _IDM_DELTA)
    if not np.isfinite(gap):
        return float(np.clip(free, -_HARD_BRAKE, a_max))
    wanted = _IDM_MIN_GAP_M + max(0.0, v * time_gap_s + v * (v - lead_speed) / (2 * np.sqrt(a_max * b)))
    interaction = a_max * (wanted / max(gap, 0.1)) ** 2
    return float(np.clip(free - interaction, -_HARD_BRAKE, a_max))


def _trajectory(road: Path2D, direction: int, lane_lateral: float, member: LaneMember, u: np.ndarray,
                after_turn: np.ndarray, exited_at: int, distance: np.ndarray) -> Trajectory:
    lateral = lane_lateral + direction * member.lateral  # member.lateral < 0 keeps to its right
    xy, heading = road.pose_at(direction * u, lateral)
    if direction < 0:
        heading = heading + np.pi
    if exited_at >= 0 and member.turn is not None:
        _, radius, angle = member.turn
        start_xy, start_heading = xy[min(exited_at, len(u) - 1)], heading[min(exited_at, len(u) - 1)]
        path = turn_path(start_xy, float(start_heading), radius, angle)
        turned_xy, turned_heading = path.pose_at(after_turn[exited_at:])
        xy = np.concatenate([xy[:exited_at], turned_xy])
        heading = np.concatenate([heading[:exited_at], turned_heading])
    return Trajectory(xy, heading, distance)
