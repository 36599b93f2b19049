"""One libsumo simulation: start with the project's options, add and place vehicles, read states back.

libsumo is a process-wide singleton (a second start silently replaces the first), so a process holds at most one
open :class:`SumoSession`; parallel runs use processes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TextIO
from xml.sax.saxutils import quoteattr

import numpy as np

from cosim.errors import CosimError
from cosim.geometry.frames import front_bumper, yaw_to_sumo_angle
from cosim.sumo.network import SumoNetwork
from cosim.sumo.routes import VehiclePlan, vtype_id

_TL_CHARS = {0: "G", 1: "y", 2: "r", 3: "O"}
_SPEED_MODE_EXACT = 0  # setSpeed is obeyed without safety checks: replayed and planned vehicles go exactly there


@dataclass(frozen=True)
class VehicleStates:
    """States of the vehicles on the network after a step. ids (M,); xy (M, 2) front bumper; angle_deg, speed (M,)."""

    ids: tuple[str, ...]
    xy: np.ndarray
    angle_deg: np.ndarray
    speed: np.ndarray


class SumoSession:
    """Context manager around libsumo.start/close with DESIGN.md's options (0.1 s, no teleports, warn on collision).

    match_threshold_m: how far from a vehicle's position moveToXY looks for lanes to map it to (SUMO's default is
    100 m, which makes every placement search a 200-m square of a dense network); where no lane is that close, the
    placement is retried with SUMO's default.
    """

    match_threshold_m: float = 5.0

    def __init__(self, network: SumoNetwork, types_file: Path, seed: int = 0, step_length: float = 0.1,
                 fcd_path: Path | None = None) -> None:
        """fcd_path: also write floating-car data there in SUMO's format (replays the run in sumo-gui)."""
        self.network = network
        self.fcd_path = fcd_path
        self._fcd: _FcdWriter | None = None
        self.types_file = types_file
        self.seed = seed
        self.step_length = step_length
        self._tls_major: dict[str, str] = {}

    def __enter__(self) -> SumoSession:
        import libsumo

        self.sumo = libsumo
        # collision.mingap-factor 0: a collision is physical contact, not a gap below minGap (SUMO's default)
        args = ["sumo", "-n", str(self.network.net_path), "-a", str(self.types_file),
                "--step-length", str(self.step_length), "--time-to-teleport", "-1", "--collision.action", "warn",
                "--collision.check-junctions", "true", "--collision.mingap-factor", "0",
                "--seed", str(int(self.seed)), "--no-step-log", "true", "--no-warnings", "true",
                "--duration-log.disable", "true", "--insertion-checks", "none"]
        try:
            libsumo.start(args)
        except libsumo.TraCIException as err:
            raise CosimError(f"SUMO failed to start: {err}", self.network.net_path) from None
        if self.fcd_path is not None:
            self._fcd = _FcdWriter(self.fcd_path, self.step_length)
        for tls in self.network.tls_links:
            phases = libsumo.trafficlight.getAllProgramLogics(tls)[0].phases
            n = len(phases[0].state)
            self._tls_major[tls] = "".join("G" if any(p.state[i] == "G" for p in phases) else "g" for i in range(n))
        return self

    def __exit__(self, *exc) -> None:
        if self._fcd is not None:
            self._fcd.close()
        self.sumo.close()

    # ----------------------------------------------------------------------------------------- vehicles
    def add(self, plan: VehiclePlan, driven_by_sumo: bool, x: float, y: float, yaw: float) -> None:
        """Insert a vehicle (of vType ``vtype_id(plan)``) in the coming step exactly at its logged centre.

        driven_by_sumo False: the vehicle is moved from outside (replayed or planned) and ignores SUMO's models.
        """
        vehicle = self.sumo.vehicle
        route_id = f"r_{plan.id}"
        self.sumo.route.add(route_id, list(plan.edges))
        # SUMO refuses a departure above the vehicle's desired speed on the lane (a logged driver speeding);
        # IDM could not hold such a speed anyway, and moved vehicles get their logged speed by place() below
        type_id = vtype_id(plan)
        desired = min(self.sumo.vehicletype.getMaxSpeed(type_id), self.sumo.vehicletype.getSpeedFactor(type_id)
                      * self.sumo.lane.getMaxSpeed(f"{plan.edges[0]}_{plan.depart_lane}"))
        vehicle.add(plan.id, route_id, type_id, depart="now", departLane=str(plan.depart_lane),
                    departPos=f"{plan.depart_pos:.3f}", departSpeed=f"{min(max(plan.depart_speed, 0.0), desired):.3f}")
        if not driven_by_sumo:
            vehicle.setSpeedMode(plan.id, _SPEED_MODE_EXACT)
            vehicle.setLaneChangeMode(plan.id, 0)
        self.place(plan.id, x, y, yaw, plan.length, plan.depart_speed, plan.lane_hints[plan.depart_step])
        if driven_by_sumo:
            vehicle.setSpeed(plan.id, -1)  # hand over to IDM once placed

    def place(self, veh_id: str, x: float, y: float, yaw: float, length: float, speed: float,
              lane_hint: str = "") -> None:
        """Put a vehicle's box centre at (x, y) with heading yaw and speed, effective in the coming step.

        lane_hint: the SUMO lane the front bumper is on, where known; it resolves overlapping lanes (the starts of
        the internal lanes of a junction), which would otherwise put vehicles on foe lanes and report collisions.
        """
        xf, yf = front_bumper(x, y, yaw, length)
        edge, index = (SumoNetwork.edge_of(lane_hint), SumoNetwork.index_of(lane_hint)) if lane_hint else ("", -1)
        angle = yaw_to_sumo_angle(yaw)
        try:
            self.sumo.vehicle.moveToXY(veh_id, edge, index, xf, yf, angle, 2, self.match_threshold_m)
        except self.sumo.TraCIException:  # no lane within match_threshold_m: SUMO's own search
            self.sumo.vehicle.moveToXY(veh_id, edge, index, xf, yf, angle, 2)
        self.sumo.vehicle.setSpeed(veh_id, max(speed, 0.0))

    def remove(self, veh_id: str) -> None:
        self.sumo.vehicle.remove(veh_id)

    def set_traffic_lights(self, states: dict[str, int]) -> None:
        """Signal states per source connector id (TL_* codes); links the log does not cover are switched off."""
        for tls, links in self.network.tls_links.items():
            major = self._tls_major[tls]
            chars = ["O"] * len(major)
            for link_index, connector in links:
                code = states.get(connector)
                if code is not None:
                    char = _TL_CHARS[int(code)]
                    chars[link_index] = major[link_index] if char == "G" else char
            self.sumo.trafficlight.setRedYellowGreenState(tls, "".join(chars))

    # ----------------------------------------------------------------------------------------- stepping
    def step(self) -> None:
        self.sumo.simulationStep()
        if self._fcd is not None:
            self._fcd.write_step(self.sumo)

    def states(self) -> VehicleStates:
        vehicle = self.sumo.vehicle
        ids = vehicle.getIDList()
        n = len(ids)
        xy = np.empty((n, 2))
        angle = np.empty(n)
        speed = np.empty(n)
        for i, veh_id in enumerate(ids):
            xy[i] = vehicle.getPosition(veh_id)
            angle[i] = vehicle.getAngle(veh_id)
            speed[i] = vehicle.getSpeed(veh_id)
        return VehicleStates(tuple(ids), xy, angle, speed)

    def collisions(self) -> list[tuple[str, str, str]]:
        """(collider, victim, type) pairs SUMO detected in the last step."""
        return [(c.collider, c.victim, c.type) for c in self.sumo.simulation.getCollisions()]

    def teleports(self) -> tuple[str, ...]:
        return tuple(self.sumo.simulation.getStartingTeleportIDList())

    def arrived(self) -> tuple[str, ...]:
        return tuple(self.sumo.simulation.getArrivedIDList())


class _FcdWriter:
    """SUMO's floating-car data (fcd-export: per step every vehicle's front bumper x, y, angle, type, speed, lane
    and position on it), written from libsumo after each step instead of by SUMO's --fcd-output.

    Why not SUMO's own writer: SUMO 1.28 dereferences every vehicle's lane when writing FCD, and a vehicle that
    moveToXY (keepRoute 2) puts beyond the network, such as a logged car a little past a dead end, has none, so
    the whole process dies with a segmentation fault. Here such a vehicle is written without lane and pos.
    """

    def __init__(self, path: Path, step_length: float) -> None:
        self.step_length = step_length
        self.steps = 0
        self.file: TextIO = open(path, "w", encoding="utf-8")  # noqa: SIM115 (closed by close())
        self.file.write('<?xml version="1.0" encoding="UTF-8"?>\n<fcd-export xmlns:xsi="http://www.w3.org/2001/'
                        'XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/fcd_file.xsd">\n')

    def write_step(self, sumo) -> None:
        """The vehicles after the step just simulated, stamped with that step's start time (as SUMO does)."""
        vehicle = sumo.vehicle
        lines = [f'    <timestep time="{self.steps * self.step_length:.2f}">']
        for veh_id in vehicle.getIDList():
            x, y = vehicle.getPosition(veh_id)
            lane = vehicle.getLaneID(veh_id)
            on_lane = f' pos="{vehicle.getLanePosition(veh_id):.2f}" lane={quoteattr(lane)}' if lane else ""
            lines.append(f"        <vehicle id={quoteattr(veh_id)} x=\"{x:.2f}\" y=\"{y:.2f}\" "
                         f'angle="{vehicle.getAngle(veh_id):.2f}" type={quoteattr(vehicle.getTypeID(veh_id))} '
                         f'speed="{vehicle.getSpeed(veh_id):.2f}"{on_lane}/>')
        lines.append("    </timestep>\n")
        self.file.write("\n".join(lines))
        self.steps += 1

    def close(self) -> None:
        self.file.write("</fcd-export>\n")
        self.file.close()
