"""DoorKey: pick up the key, unlock the door, reach the goal (the real MiniGrid DoorKey-8x8).

Spec
----
* World: ``minigrid.envs.DoorKeyEnv(size=8)`` (minigrid 3.2.0), the ``MiniGrid-DoorKey-8x8``
  layout: an 8 x 8 grid with a wall border and a vertical wall at column ``split`` in [2, 5]
  holding one locked yellow door; the agent and the yellow key start left of the wall, the
  goal is the bottom-right interior cell ``(6, 6)``. MiniGrid's own step limit is set out of
  reach (this class owns the time limit) and its egocentric observation, unused here, is not
  computed. Coordinates are MiniGrid's ``(x, y)``: x the column
  (rightwards), y the row (downwards); directions 0 right (+x), 1 down (+y), 2 left, 3 up.
* Task: one layout, i.e. ``reset(seed=layout_seed)`` of the MiniGrid env (same seed, same
  layout). The task set holds ``num_tasks`` distinct layout seeds (20 by default), one
  start/goal variant each.
* Action space: ``Discrete(6)``, MiniGrid's actions without ``done`` (a no-op):
  0 turn left, 1 turn right, 2 forward, 3 pickup, 4 drop, 5 toggle.
* Observation (reactive policy): a flat ``float32`` vector of shape ``(453,)``, values in
  {0, 1}. Entries ``[0, 448)`` are a ``(7, 8, 8)`` one-hot image, index
  ``channel * 64 + y * 8 + x``, with channels (wall, key, goal, door_locked, door_closed,
  door_open, agent); the door channels stay set under the agent and the key channel is empty
  while the key is carried. Entries ``[448, 452)`` one-hot the agent's direction, entry
  ``452`` is 1 while the agent carries the key.
* Reward: -1 per step. Termination: the agent stands on the goal. Truncation: 250 steps.
* Distance feature: the world model's heuristic of the current state (no search).
* World model: state ``(agent_x, agent_y, agent_dir, carrying_key, key_pos, door_state)``
  with ``key_pos`` an ``(x, y)`` cell or None while carried and ``door_state`` 0 open,
  1 closed, 2 locked (MiniGrid's encoding). Transitions reproduce MiniGrid 3.2.0's rules
  exactly, no-ops included: forward enters an empty cell, the goal or an open door only;
  pickup takes the key from the cell in front if nothing is carried; drop puts the key on the
  cell in front only if that cell is empty (not a wall, the goal or the door, even an open
  one); toggle unlocks a locked door (it opens) when the key is carried, flips an unlocked
  door open <-> closed (whether or not the key is carried), and does nothing elsewhere.
  Heuristic (admissible and consistent for unit costs; a test checks both on every reachable
  state of every task against an exact reverse search): in the doorway or right of the wall,
  the Manhattan distance to the goal. Left of the wall every path goes through the door's left
  neighbour L, steps forward into the doorway and on to the goal, so the bound is
  ``|agent - L| + [door not open] + 1 + |door - goal|``; while the door is locked and the key
  lies on the floor, the agent must first reach a cell next to the key and pick it up, then walk
  from there to L and toggle: ``(|agent - key| - 1) + 1 + max(|key - L| - 1, 0) + 1 + 1 +
  |door - goal|``. A bound that ignores the key leads depth-limited plans to the locked door,
  where they stop (docs/doorkey_baselines.md).
* Moving world (``EnvConfig(dynamics="moving")``, :mod:`wtp_sim.moving`, the routes' choice in
  :mod:`wtp_sim.doorkey_routes`): ``NUM_MOVERS`` = 2
  blocks per task, each patrolling a straight run of 3-4 free cells, first runs that cross a
  shortest path start -> key -> door -> goal, then others. A run is used only if the task stays
  solvable with the whole run walled up (start, a cell next to the key, the door and the goal
  still connected), so the agent can always go around a mover and never has to follow one down
  a corridor; runs are disjoint and avoid the start, the key, the door and the goal. A mover acts
  like a wall on its cell: forward into it and a drop onto it do nothing (MiniGrid's rules for a
  wall there), and it turns back before the agent and before the key lying on the floor. The
  observation keeps its shape: the movers are drawn in the wall channel. The agent's state is
  written back into the MiniGrid env after each step (:meth:`DoorKeyEnv.put_agent`); a test holds
  the model to MiniGrid stepping with walls placed on the movers' cells. State
  ``((x, y, dir, carrying, key, door), movers)``.
"""

from __future__ import annotations

from typing import ClassVar

import gymnasium as gym
import numpy as np
from minigrid.core.world_object import Door, Key, Wall
from minigrid.envs import DoorKeyEnv as MiniGridDoorKey

from wtp_sim.base import TaskEnv
from wtp_sim.doorkey_model import (
    DIR_DX,
    DIR_DY,
    DOOR_CLOSED,
    DOOR_LOCKED,
    DOOR_OPEN,
    DROP,
    FORWARD,
    NUM_ACTIONS,
    BlockedDoorKeyModel,
    Cell,
    DoorKeyModel,
    DoorKeyState,
    DoorKeyTask,
)
from wtp_sim.doorkey_routes import mover_routes
from wtp_sim.env_config import EnvConfig
from wtp_sim.planning_problem import PlanningProblem

SIZE = 8
MINIGRID_MAX_STEPS = 2**30  # never reached: TaskEnv truncates at max_steps
# Observation layout (see the module docstring).
CHANNELS = ("wall", "key", "goal", "door_locked", "door_closed", "door_open", "agent")
WALL_CH, KEY_CH, GOAL_CH, DOOR_LOCKED_CH, DOOR_CLOSED_CH, DOOR_OPEN_CH, AGENT_CH = range(len(CHANNELS))
DOOR_CHANNEL = {DOOR_LOCKED: DOOR_LOCKED_CH, DOOR_CLOSED: DOOR_CLOSED_CH, DOOR_OPEN: DOOR_OPEN_CH}
GRID_OBS = len(CHANNELS) * SIZE * SIZE
DIR_OFFSET = GRID_OBS
CARRYING_OFFSET = GRID_OBS + 4
OBS_SIZE = GRID_OBS + 5


class DoorKeyEnv(TaskEnv[DoorKeyState]):
    __doc__ = __doc__

    name: ClassVar[str] = "doorkey"
    title: ClassVar[str] = "DoorKey"
    plan_horizons: ClassVar[tuple[int, int, int]] = (4, 8, 12)
    task_horizon: ClassVar[int] = 25
    default_max_steps: ClassVar[int] = 250
    default_timesteps: ClassVar[int] = 60_000
    distance_scale: ClassVar[float] = 12.0  # mean distance at the 20 default starts (optimal plan: 17.9)
    task_fingerprint: ClassVar[str] = "cf6739de927866f5"
    moving_supported: ClassVar[bool] = True

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None) -> None:
        super().__init__(config, render_mode)
        self.action_space = gym.spaces.Discrete(NUM_ACTIONS)
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(OBS_SIZE,), dtype=np.float32)
        self._minigrid = _make_minigrid()
        self._models: dict[int, DoorKeyModel] = {}
        self._static_obs: dict[int, np.ndarray] = {}
        self._key: Key | None = None
        self._door: Door | None = None

    @classmethod
    def generate_tasks(cls, rng: np.random.Generator, count: int) -> list[DoorKeyTask]:
        minigrid = _make_minigrid()
        seeds: list[int] = []
        while len(seeds) < count:
            seed = int(rng.integers(2**31))
            if seed not in seeds:
                seeds.append(seed)
        return [_read_layout(minigrid, seed) for seed in seeds]

    def model_for(self, task: int, variant: int) -> DoorKeyModel:
        if task not in self._models:
            self._models[task] = DoorKeyModel(self.tasks[task])
        return self._models[task]

    def _load(self, task: int, variant: int) -> None:
        spec = self.tasks[task]
        self._minigrid.reset(seed=spec.layout_seed)
        key, door = self._minigrid.grid.get(*spec.key), self._minigrid.grid.get(*spec.door)
        assert isinstance(key, Key) and isinstance(door, Door), f"doorkey: task {task} has no key or door"
        self._key, self._door = key, door
        assert self._minigrid_state() == spec.start_state, (
            f"doorkey: MiniGrid seed {spec.layout_seed} no longer generates task {task}'s layout; "
            "the task set was built with minigrid 3.2.0"
        )

    def _apply(self, action: int) -> None:
        self._minigrid.step(action)  # MiniGrid's reward and termination are ignored

    @property
    def state(self) -> DoorKeyState:
        return self._minigrid_state()

    def _minigrid_state(self) -> DoorKeyState:
        """The agent's state as the MiniGrid env holds it (a moving world adds its movers to ``state``)."""
        env = self._minigrid
        key, door = self._key, self._door
        assert key is not None and door is not None, "doorkey: call reset() first"
        carrying = env.carrying is key
        position = key.cur_pos
        key_pos = None if carrying or position is None else (int(position[0]), int(position[1]))
        door_state = DOOR_OPEN if door.is_open else (DOOR_LOCKED if door.is_locked else DOOR_CLOSED)
        return (
            int(env.agent_pos[0]),
            int(env.agent_pos[1]),
            int(env.agent_dir),
            carrying,
            key_pos,
            door_state,
        )

    def is_success(self) -> bool:
        cell = self._minigrid.grid.get(*self._minigrid.agent_pos)
        return cell is not None and cell.type == "goal"

    def distance_to_goal(self) -> float:
        """The world model's staged heuristic (module docstring) at the current state."""
        return self.world_model().heuristic(self._minigrid_state())

    def observation_for(self, task: int, variant: int, state: DoorKeyState) -> np.ndarray:
        x, y, d, carrying, key, door = state
        if task not in self._static_obs:
            self._static_obs[task] = _static_observation(self.tasks[task])
        obs = self._static_obs[task].copy()
        dx, dy = self.tasks[task].door
        obs[DOOR_CHANNEL[door] * SIZE * SIZE + dy * SIZE + dx] = 1.0
        if key is not None:
            obs[KEY_CH * SIZE * SIZE + key[1] * SIZE + key[0]] = 1.0
        obs[AGENT_CH * SIZE * SIZE + y * SIZE + x] = 1.0
        obs[DIR_OFFSET + d] = 1.0
        obs[CARRYING_OFFSET] = float(carrying)
        return obs

    state_size: ClassVar[int] = 7

    def encode_state(self, state: DoorKeyState) -> list[int]:
        x, y, d, carrying, key, door = state
        kx, ky = key if key is not None else (-1, -1)
        return [x, y, d, int(carrying), kx, ky, door]

    def decode_state(self, values: list[int]) -> DoorKeyState:
        x, y, d, carrying, kx, ky, door = values
        inside = 0 < x < SIZE - 1 and 0 < y < SIZE - 1
        if not inside or d not in range(4) or carrying not in (0, 1) or door not in (0, 1, 2):
            raise ValueError(
                f"doorkey: state [x, y, dir, carrying, key_x, key_y, door] out of range: {values} "
                f"(x, y in [1, {SIZE - 2}], dir in 0..3, carrying 0/1, door 0 open/1 closed/2 locked)"
            )
        if bool(carrying) != ((kx, ky) == (-1, -1)):
            raise ValueError(f"doorkey: key position must be (-1, -1) exactly when carried, got {values}")
        return (x, y, d, bool(carrying), None if carrying else (kx, ky), door)

    def check_state(self, task: int, variant: int, state: DoorKeyState) -> None:
        x, y, _, _, key, door = state
        model = self.model_for(task, variant)
        if (x, y) in model.walls:
            raise ValueError(f"doorkey: the agent cannot stand in the wall at {(x, y)} of task {task}")
        if (x, y) == model.door and door != DOOR_OPEN:
            raise ValueError(f"doorkey: the agent cannot stand in the doorway {(x, y)} of a closed or locked door")
        if key is not None and (key in model.no_drop or key == (x, y)):
            raise ValueError(f"doorkey: the key cannot lie at {key} (a wall, the door, the goal or the agent's cell)")

    def render(self) -> np.ndarray:
        """MiniGrid's own full-grid RGB frame, ``(128, 128, 3)`` uint8 (16 pixels per cell)."""
        return self._minigrid.get_frame(highlight=False, tile_size=16)

    def draw(self, task: int, variant: int, states) -> tuple[np.ndarray, np.ndarray]:
        """MiniGrid's frame of the task's start and the agent's cell centres (x right, y down)."""
        minigrid = _make_minigrid()  # a separate instance: drawing leaves the live episode alone
        minigrid.reset(seed=self.tasks[task].layout_seed)
        frame = minigrid.get_frame(highlight=False, tile_size=16)
        points = np.array([[s[0] * 16 + 8, s[1] * 16 + 8] for s in states], dtype=np.float64).reshape(-1, 2)
        return frame, points

    # -- moving world hooks (wtp_sim.moving.MovingHooks) -----------------------------------------

    def mover_routes(self, task: int, variant: int, rng: np.random.Generator) -> tuple[tuple[Cell, ...], ...]:
        """Straight runs of free cells that leave the task solvable when walled up, preferably crossing a
        shortest start -> key -> door -> goal path (module docstring; :mod:`wtp_sim.doorkey_routes`)."""
        walls = self.model_for(task, variant).walls
        free = {(x, y) for x in range(1, SIZE - 1) for y in range(1, SIZE - 1) if (x, y) not in walls}
        return mover_routes(self.tasks[task], free, rng)

    def transition_among(self, task: int, variant: int, agent: DoorKeyState, action: int, obstacles) -> DoorKeyState:
        x, y, d = agent[0], agent[1], agent[2]
        if action in (FORWARD, DROP) and (x + DIR_DX[d], y + DIR_DY[d]) in obstacles:
            return agent  # a wall there: forward and drop do nothing
        return self.model_for(task, variant).transition(agent, action)

    def mover_overlaps(self, agent: DoorKeyState, position: Cell) -> bool:
        return position == (agent[0], agent[1]) or position == agent[4]  # the agent, or the key on the floor

    def observation_among(self, task: int, variant: int, agent: DoorKeyState, obstacles) -> np.ndarray:
        obs = DoorKeyEnv.observation_for(self, task, variant, agent)
        for x, y in obstacles:
            obs[WALL_CH * SIZE * SIZE + y * SIZE + x] = 1.0
        return obs

    def problem_among(self, task: int, variant: int, agent: DoorKeyState, obstacles) -> PlanningProblem:
        if not obstacles:
            return PlanningProblem(self.model_for(task, variant), agent)
        return PlanningProblem(BlockedDoorKeyModel(self.tasks[task], frozenset(obstacles)), agent)

    def put_agent(self, agent: DoorKeyState) -> None:
        """Write the agent's state into the MiniGrid env: its cell and direction, the key (carried or on
        its cell) and the door's state."""
        env, key, door = self._minigrid, self._key, self._door
        assert key is not None and door is not None, "doorkey: call reset() first"
        x, y, d, carrying, key_pos, door_state = agent
        env.agent_pos, env.agent_dir = (x, y), d
        if key.cur_pos is not None and tuple(key.cur_pos) != (-1, -1):  # MiniGrid's position of a carried key
            kx, ky = int(key.cur_pos[0]), int(key.cur_pos[1])
            if env.grid.get(kx, ky) is key:
                env.grid.set(kx, ky, None)
        if carrying:
            env.carrying = key  # type: ignore[assignment]  # minigrid annotates it as always None
            key.cur_pos = (-1, -1)
        else:
            assert key_pos is not None
            env.carrying = None
            env.grid.set(key_pos[0], key_pos[1], key)
            key.cur_pos = key_pos
        door.is_open, door.is_locked = door_state == DOOR_OPEN, door_state == DOOR_LOCKED

    def minigrid_step_among(self, action: int, obstacles) -> DoorKeyState:
        """MiniGrid's own step of the current agent state with walls on the ``obstacles`` cells (taken away
        again after the step); the agent's state after it. What :meth:`transition_among` must equal."""
        grid = self._minigrid.grid
        cells: list[Cell] = [(int(x), int(y)) for x, y in obstacles]
        for x, y in cells:
            assert grid.get(x, y) is None, f"doorkey: a mover on occupied cell {(x, y)}"
            grid.set(x, y, Wall())
        try:
            self._minigrid.step(action)
        finally:
            for x, y in cells:
                grid.set(x, y, None)
        return self._minigrid_state()


class _BlindMiniGridDoorKey(MiniGridDoorKey):
    """MiniGrid's DoorKey with its egocentric 7 x 7 view switched off; the dynamics are inherited.

    ``step`` and ``reset`` return None as MiniGrid's observation. That view is never read here
    (the env builds its own full-grid observation) and was most of a step's cost
    (docs/benchmarks.md, "Offline core").
    """

    def gen_obs(self) -> None:
        return None


def _make_minigrid() -> MiniGridDoorKey:
    return _BlindMiniGridDoorKey(size=SIZE, max_steps=MINIGRID_MAX_STEPS)


def _read_layout(minigrid: MiniGridDoorKey, seed: int) -> DoorKeyTask:
    minigrid.reset(seed=seed)
    grid = minigrid.grid
    walls = tuple(tuple(_cell_type(grid.get(x, y)) == "wall" for x in range(SIZE)) for y in range(SIZE))
    found: dict[str, tuple[Cell, object]] = {}
    for y in range(SIZE):
        for x in range(SIZE):
            obj = grid.get(x, y)
            if obj is not None and obj.type in ("door", "key", "goal"):
                assert obj.type not in found, f"doorkey: seed {seed} has two {obj.type}s"
                found[obj.type] = ((x, y), obj)
    assert set(found) == {"door", "key", "goal"}, f"doorkey: seed {seed} lacks one of door/key/goal"
    door = found["door"][1]
    key = found["key"][1]
    assert isinstance(door, Door) and door.is_locked, f"doorkey: seed {seed} door does not start locked"
    # The model assumes the one key opens the one door.
    assert isinstance(key, Key) and key.color == door.color, f"doorkey: seed {seed} key does not fit the door"
    return DoorKeyTask(
        layout_seed=seed,
        walls=walls,
        door=found["door"][0],
        door_color=door.color,
        key=found["key"][0],
        goal=found["goal"][0],
        agent_start=(int(minigrid.agent_pos[0]), int(minigrid.agent_pos[1])),
        agent_start_dir=int(minigrid.agent_dir),
    )


def _cell_type(obj: object) -> str | None:
    return None if obj is None else str(getattr(obj, "type", None))


def _static_observation(task: DoorKeyTask) -> np.ndarray:
    # The parts of the observation that never change within a task: walls and goal.
    obs = np.zeros(OBS_SIZE, dtype=np.float32)
    image = obs[:GRID_OBS].reshape(len(CHANNELS), SIZE, SIZE)
    image[WALL_CH] = np.array(task.walls, dtype=np.float32)
    image[GOAL_CH, task.goal[1], task.goal[0]] = 1.0
    return obs
