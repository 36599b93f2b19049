"""The closed-loop environment: one scenario in one libsumo simulation, stepped by whoever drives the ego.

    env = ClosedLoopEnv()
    obs = env.reset(scenario, config)        # step 0: the ego at its logged state
    while not env.done:
        obs = env.step(ego_state)            # (4,) x, y, yaw, speed of the ego's box centre at the next step
    outcome = env.close()

Step i (t = i * dt) is the state after the (i + 1)-th ``simulationStep``. Before that step the environment places
the ego, lets the agent controllers retire and move their agents, inserts the agents that appear at i (each exactly
at its logged state; a vehicle SUMO still drives past the end of its log that sits where one is inserted is removed
first and counted as ``continuations_removed``), and sets the logged signal states; SUMO-driven agents are moved by
SUMO itself and so see the others one step late, as SUMO always does. After it, every vehicle's box centre, heading
and speed are read back and the event recorders observe the step. Agents the scenario lists as
``scripted_agents`` (a test device drove them in the log: the driver-style world's wave maker) replay their log
in every agent mode.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.agents.controllers import AgentController, LogReplay, SumoIDM, fill_gaps
from cosim.agents.sources import apply_overrides, parse_source
from cosim.core.params import IDMParams
from cosim.core.run import RunConfig
from cosim.core.scenario import Scenario
from cosim.env.recorders import Collisions, InsertionFailures, PlacementErrors, StepFrame, Teleports, emergency_brakes
from cosim.errors import CosimError
from cosim.geometry.frames import box_centre, sumo_angle_to_yaw, wrap_angle
from cosim.planning.base import Observation
from cosim.sumo.network import SumoNetwork, convert
from cosim.sumo.routes import RoutePlan, plan_routes, write_route_file, write_types_file
from cosim.sumo.session import SumoSession

AGENT_MODES = ("log", "idm")
#: Steps of ego history in an observation (2 s and now).
EGO_HISTORY_STEPS = 21
#: Steps of agent history in an observation (the last 2 s, now last).
AGENT_HISTORY_STEPS = 20
#: Room kept ahead of and behind a logged agent at its insertion, clear of vehicles past the end of their log (m).
CLEARANCE_M = 1.0


def check_agent_mode(name: str) -> None:
    """A one-line error unless ``name`` is an agent mode the environment has."""
    if name not in AGENT_MODES:
        raise CosimError(f"unknown agent mode {name!r} (expected {' or '.join(AGENT_MODES)})")


def prepare_network(scenario: Scenario) -> SumoNetwork:
    """The scenario's SUMO network (built once, then taken from the cache)."""
    tls_connectors = scenario.traffic_lights.lane_ids if scenario.traffic_lights is not None else ()
    return convert(scenario.lane_graph, scenario.lefthand, tls_connectors, where=f"scenario {scenario.id}")


@dataclass(frozen=True)
class EnvOutcome:
    """What the environment recorded over a run of T steps with N scenario agents (rows in scenario order).

    ego: (T, 4) and agent_states: (N, T, 4) x, y, yaw, speed of box centres (NaN where absent); agent_present (N, T).
    events: {"collisions", "teleports", "insertion_failures", "emergency_brakes"}: lists of event records.
    validity: the run's validity record. simulated_rows: rows of the vehicles SUMO carried. sim_s: seconds spent in
    SUMO and its read-back; conversion_s: building (or fetching) the network. warnings: the parameter source's notes.
    """

    ego: np.ndarray
    agent_states: np.ndarray
    agent_present: np.ndarray
    events: dict
    validity: dict
    simulated_rows: np.ndarray
    sim_s: float
    conversion_s: float
    warnings: tuple[str, ...] = ()


class ClosedLoopEnv:
    """``reset(scenario, config)`` / ``step(ego_state)`` over a SUMO session; see the module docstring.

    bundle_dir: also write the SUMO bundle there (network.net.xml, routes.rou.xml; with ``fcd`` floating-car data
    in SUMO's format and a replay config for sumo-gui). FCD is opt-in: it reads every vehicle's lane each step.
    """

    def __init__(self, bundle_dir: Path | None = None, fcd: bool = False) -> None:
        self.bundle_dir = bundle_dir
        self.fcd = fcd
        self._stack: ExitStack | None = None

    # ------------------------------------------------------------------------------------------- set-up
    def reset(self, scenario: Scenario, config: RunConfig) -> Observation:
        """Build the network, routes and controllers, start SUMO and run step 0; the observation of step 0."""
        if not scenario.has_ego:
            raise CosimError("has no ego: a scene without a recorded ego can be fitted (cosim fit), not run "
                             "closed-loop", scenario.id)
        check_agent_mode(config.agents)
        self.close_session()
        source = parse_source(config.params)
        t0 = time.perf_counter()
        self.network = network = prepare_network(scenario)
        self.conversion_s = time.perf_counter() - t0
        self.routes = routes = plan_routes(scenario, network)
        agents = scenario.agents
        rows = agents.index
        # agents a test device drove in the log (the driver-style world's wave maker) replay it in every mode: the
        # disturbance they carry is the scenario's, not a driver's
        scripted = scenario.scripted_agents
        driven = sorted(a for a in routes.agents if config.agents == "idm" and agents.types[rows[a]] == "vehicle"
                        and a not in scripted)
        self.params = apply_overrides(source.params_for(scenario, driven, 0.0), config.overrides,
                                      config.override_mode)
        self.warnings = source.notes(scenario) if driven else ()
        self.scenario, self.config = scenario, config
        self._filled = fill_gaps(agents)
        self.controllers = self._controllers(scenario, routes, self.params, self._filled)
        self._controller_of = {a: c for c in self.controllers for a in c.agent_ids}
        self._start_session(scenario, routes, self.params)

        steps, n = scenario.num_steps, agents.num
        self._lengths = np.array([*agents.length, scenario.ego.length[0]])
        self._insert_at: dict[int, list[str]] = {}
        self._last_logged = np.full(agents.num, -1, dtype=np.int64)
        for agent_id in routes.agents:
            logged = np.flatnonzero(agents.valid[rows[agent_id]])
            self._insert_at.setdefault(int(logged[0]), []).append(agent_id)
            self._last_logged[rows[agent_id]] = int(logged[-1])
        past = scenario.history.num_steps if scenario.history is not None else 0
        self._past = past  # agent rows of _states hold the logged history first (observations only)
        self._ego = np.full((steps, 4), np.nan)
        self._states = np.full((n, past + steps, 4), np.nan)
        self._present = np.zeros((n, past + steps), dtype=bool)
        if past:
            h = scenario.history.agents
            self._states[:, :past] = np.stack([h.x, h.y, h.yaw, h.speed], axis=-1)
            self._present[:, :past] = h.valid
            self._states[:, :past][~h.valid] = np.nan
        self._alive: set[str] = set()
        self._placed: dict[str, np.ndarray] = {}
        self._collisions, self._teleports = Collisions(), Teleports()
        self._insertions, self._placements = InsertionFailures(), PlacementErrors()
        self._sim_s = 0.0
        self.step_index = -1
        ego_log = scenario.ego
        return self._advance(np.array([ego_log.x[0, 0], ego_log.y[0, 0], ego_log.yaw[0, 0], ego_log.speed[0, 0]]))

    @staticmethod
    def _controllers(scenario: Scenario, routes: RoutePlan, params: dict[str, IDMParams], filled: np.ndarray
                     ) -> tuple[AgentController, ...]:
        """SUMO's IDM for the agents with parameters, log replay for every other agent SUMO carries."""
        replayed = [a for a in routes.agents if a not in params]
        return (LogReplay(replayed, scenario.agents, filled, routes.agents),
                SumoIDM([a for a in routes.agents if a in params]))

    def _start_session(self, scenario: Scenario, routes: RoutePlan, params: dict[str, IDMParams]) -> None:
        stack = ExitStack()
        try:
            tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="cosim-run-")))
            types_file = tmp / "vtypes.add.xml"
            write_types_file(types_file, routes, params)
            bundle = self.bundle_dir
            if bundle is not None:
                shutil.copyfile(self.network.net_path, bundle / "network.net.xml")
                if self.fcd:  # SUMO's tools/fcdReplay.py shows fcd.xml on this config in sumo-gui
                    (bundle / "replay.sumocfg").write_text(
                        f'<configuration><input><net-file value="network.net.xml"/></input><time><begin value="0"/>'
                        f'<end value="{scenario.num_steps * scenario.dt:.3f}"/><step-length value="{scenario.dt}"/>'
                        "</time></configuration>\n")
                write_route_file(bundle / "routes.rou.xml", routes, params, scenario.dt)
            fcd_path = bundle / "fcd.xml" if bundle is not None and self.fcd else None
            self.sim = stack.enter_context(SumoSession(self.network, types_file, seed=self.config.seed,
                                                       step_length=scenario.dt, fcd_path=fcd_path))
        except BaseException:
            stack.close()
            raise
        self._stack = stack

    # ------------------------------------------------------------------------------------------- stepping
    @property
    def done(self) -> bool:
        """Whether the last step of the scenario has been simulated."""
        return self.step_index >= self.scenario.num_steps - 1

    def step(self, ego_state: np.ndarray) -> Observation:
        """Simulate the next step with the ego's box centre at ``ego_state`` (x, y, yaw, speed); its observation."""
        if self._stack is None or self.done:
            raise CosimError("step() after the scenario ended or before reset()", self.scenario.id)
        return self._advance(np.asarray(ego_state))

    def _advance(self, target: np.ndarray) -> Observation:
        i = self.step_index + 1
        sim, routes, agents = self.sim, self.routes, self.scenario.agents
        t0 = time.perf_counter()
        placed = self._placed
        placed.clear()
        if i == 0:
            sim.add(routes.ego, False, *target[:3])
            sim.sumo.vehicle.setSpeed("ego", float(target[3]))
        else:
            sim.place("ego", *target[:3], routes.ego.length, float(target[3]))
        placed["ego"] = target[:2]
        for controller in self.controllers:
            controller.retire(i, sim, self._alive)
        for agent_id in self._insert_at.get(i, ()):
            state = self._filled[agents.index[agent_id], i]
            for other in self._continuations_in_the_way(agents.index[agent_id], state, i):
                sim.remove(other)
                self._alive.discard(other)
                self._insertions.note_cleared(i, other, agent_id)
            try:
                sim.add(routes.agents[agent_id], self._controller_of[agent_id].sumo_driven, *state[:3])
            except sim.sumo.TraCIException as err:
                self._insertions.note(i, agent_id, str(err))
                continue
            self._alive.add(agent_id)
            placed[agent_id] = state[:2]
        for controller in self.controllers:
            controller.move(i, sim, self._alive, placed)
        lights = self.scenario.traffic_lights
        if lights is not None and self.network.tls_links:
            sim.set_traffic_lights(dict(zip(lights.lane_ids, lights.states[i].tolist(), strict=True)))
        sim.step()
        frame = self._read_back(i, t0)
        self._sim_s += time.perf_counter() - t0
        self._alive.difference_update(sim.arrived())
        for recorder in (self._teleports, self._collisions):
            recorder.observe(frame)
        if "ego" not in frame.ids:
            raise CosimError(f"the ego left the network at step {i}", self.scenario.id)
        self.step_index = i
        return self.observation(i)

    def _continuations_in_the_way(self, row: int, state: np.ndarray, i: int) -> list[str]:
        """Vehicles SUMO still drives past the end of their log (the continuation beyond the log) whose box, at the
        last step, overlaps the box of the logged agent about to be inserted (with CLEARANCE_M to spare ahead and
        behind): left there, they would collide with it at once, an artefact of the continuation, not of driving."""
        agents, column = self.scenario.agents, self._past + i - 1
        if i == 0:
            return []
        ended = [a for a in self._alive if self._last_logged[agents.index[a]] < i]
        if not ended:
            return []
        others = np.array([agents.index[a] for a in ended])
        xy = self._states[others, column, :2] - state[:2]
        cos, sin = np.cos(state[2]), np.sin(state[2])
        along, across = xy[:, 0] * cos + xy[:, 1] * sin, -xy[:, 0] * sin + xy[:, 1] * cos
        hit = ((np.abs(along) < (agents.length[row] + agents.length[others]) / 2 + CLEARANCE_M)
               & (np.abs(across) < (agents.width[row] + agents.width[others]) / 2))
        return sorted(ended[k] for k in np.flatnonzero(hit))

    def _read_back(self, i: int, t0: float) -> StepFrame:
        """Box centres, headings and speeds of every vehicle after step i into the state arrays."""
        vs = self.sim.states()
        rows, n = self.scenario.agents.index, self.scenario.agents.num
        idx = np.array([rows[v] if v != "ego" else n for v in vs.ids], dtype=np.int64)  # n: the ego
        yaw = wrap_angle(sumo_angle_to_yaw(vs.angle_deg))
        centre = np.column_stack(box_centre(vs.xy[:, 0], vs.xy[:, 1], yaw, self._lengths[idx]))
        frame = StepFrame(i, i * self.scenario.dt, self.sim, vs.ids, centre, self._placed)
        column = self._past + i
        states = np.column_stack([centre, yaw, vs.speed])
        is_agent = idx < n
        self._states[idx[is_agent], column] = states[is_agent]
        self._present[idx[is_agent], column] = True
        if not is_agent.all():
            self._ego[i] = states[np.flatnonzero(~is_agent)[0]]
        self._placements.observe(frame)
        return frame

    def observation(self, step: int) -> Observation:
        """What a planner sees at ``step`` (the current state last in every history)."""
        agents = self.scenario.agents
        column = self._past + step
        here = np.flatnonzero(self._present[:, column])
        lo = max(0, step - EGO_HISTORY_STEPS + 1)
        first = column - AGENT_HISTORY_STEPS + 1
        history = np.full((len(here), AGENT_HISTORY_STEPS, 4), np.nan)
        valid = np.zeros((len(here), AGENT_HISTORY_STEPS), dtype=bool)
        start = max(first, 0)
        history[:, start - first:] = self._states[here, start:column + 1]
        valid[:, start - first:] = self._present[here, start:column + 1]
        lights = self.scenario.traffic_lights
        tl = {} if lights is None else dict(zip(lights.lane_ids, lights.states[step].tolist(), strict=True))
        return Observation(step, step * self.scenario.dt, self._ego[lo:step + 1].copy(),
                           tuple(agents.ids[r] for r in here), tuple(agents.types[r] for r in here),
                           self._states[here, column].copy(), np.column_stack([agents.length[here],
                                                                                agents.width[here]]),
                           tl, history, valid)

    # ------------------------------------------------------------------------------------------- end
    def close_session(self) -> None:
        """Stop SUMO (if running) and drop the run's temporary files."""
        if self._stack is not None:
            stack, self._stack = self._stack, None
            stack.close()

    def close(self) -> EnvOutcome:
        """Stop SUMO; everything recorded (see EnvOutcome)."""
        self.close_session()
        scenario, rows = self.scenario, self.scenario.agents.index
        states, present = self._states[:, self._past:], self._present[:, self._past:]
        driven = sorted(self.params)
        driven_rows = np.array([rows[a] for a in driven], dtype=np.int64)
        brakes = emergency_brakes(states[driven_rows], present[driven_rows], scenario.dt, driven)
        events = {"collisions": self._collisions.events(), "teleports": self._teleports.events(),
                  "insertion_failures": self._insertions.events(), "emergency_brakes": brakes,
                  "continuations_removed": self._insertions.cleared()}
        validity = {**self._teleports.validity(), **self._collisions.validity(), **self._insertions.validity(),
                    **self._placements.validity(), "emergency_brakes": len(brakes),
                    "unmatched_agents": list(self.routes.unmatched)}
        simulated = np.array([rows[a] for a in self.routes.agents if scenario.agents.types[rows[a]] == "vehicle"],
                             dtype=np.int64)
        return EnvOutcome(self._ego, np.ascontiguousarray(states), np.ascontiguousarray(present), events, validity,
                          simulated, self._sim_s, self.conversion_s, self.warnings)

    def __enter__(self) -> ClosedLoopEnv:
        return self

    def __exit__(self, *exc) -> None:
        self.close_session()
