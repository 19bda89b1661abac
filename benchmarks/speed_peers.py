"""The peers of ``benchmarks/speed.py``: MPE2, navground and a VMAS scenario.

Each is optional (``pip install mpe2 vmas navground``) and imported only when used.
"""

from __future__ import annotations

import importlib
import pkgutil
import re
from typing import Any

import numpy as np
from speed_common import DT, MAX_CYCLES, NAVGROUND_STEPS, SEED, StepFn, _version


def mpe_spread_module() -> Any:
    """MPE2's newest ``simple_spread_v*`` module (``v3`` in 1.1, ``v4`` in 1.2, ...).

    Raises:
        ImportError: mpe2 is missing or ships no ``simple_spread_v*``.
    """
    import mpe2

    found = []
    for info in pkgutil.iter_modules(mpe2.__path__):
        match = re.fullmatch(r"simple_spread_v(\d+)", info.name)
        if match:
            found.append((int(match.group(1)), info.name))
    if not found:
        raise ImportError(f"mpe2 {_version('mpe2')} has no simple_spread_v* module")
    return importlib.import_module(f"mpe2.{max(found)[1]}")


NAVGROUND_YAML = """
type: Cross
side: {side}
tolerance: 0.5
agent_margin: 0.1
groups:
  - type: thymio
    number: {n}
    radius: 0.08
    control_period: {control_period}
    kinematics: {{type: 2WDiff, wheel_axis: 0.094, max_speed: 0.166}}
    behavior: {{type: ORCA, optimal_speed: 0.12, horizon: 5.0, safety_margin: 0.02}}
    state_estimation: {{type: Bounded, range: 100.0}}
"""
"""navground's ``Cross`` scenario: agents shuttle between the four sides of a square
(they never idle); two-wheeled (``2WDiff``) Thymio-sized agents with ORCA that see
every other agent (like formation_env's observation)."""


def navground_world(n: int, control_period: float = 0.0) -> Any:
    """One navground world of ``n`` two-wheeled ORCA agents (density kept over n).

    Args:
        n: number of agents.
        control_period: ORCA's period [s]; 0 runs it every step.

    Returns:
        The world (``world.run(steps, dt)`` steps it).
    """
    from navground import sim

    side = 2.0 * (n / 10) ** 0.5
    yaml = NAVGROUND_YAML.format(n=n, side=side, control_period=control_period)
    return sim.load_scenario(yaml).make_world(seed=SEED)


def _navground_stepper(n: int, control_period: float) -> StepFn:
    world = navground_world(n, control_period)

    def step(k: int) -> int:
        world.run(NAVGROUND_STEPS, DT)
        return NAVGROUND_STEPS * n

    return step


def _vmas_scenario_class() -> type:
    """A VMAS scenario: N differential-drive agents, collisions on or off."""
    import torch
    from vmas.simulator.core import Agent, Sphere, World
    from vmas.simulator.dynamics.diff_drive import DiffDrive
    from vmas.simulator.scenario import BaseScenario

    class DiffDriveTeam(BaseScenario):
        """N agents with VMAS's ``DiffDrive``; trivial observation, zero reward."""

        def make_world(self, batch_dim: int, device: Any, **kwargs: Any) -> World:
            n_agents = kwargs.pop("n_agents", 3)
            collide = kwargs.pop("collide", True)
            if kwargs:
                raise ValueError(f"unknown scenario kwargs {sorted(kwargs)}")
            world = World(batch_dim, device, dt=DT, substeps=1)
            for i in range(n_agents):
                world.add_agent(
                    Agent(
                        name=f"robot_{i}",
                        shape=Sphere(radius=0.0375),  # formation_env's body radius
                        collide=collide,  # VMAS's pairwise collision forces
                        u_range=1.0,  # actions are [v, omega] in [-1, 1]
                        dynamics=DiffDrive(world, integration="rk4"),
                    )
                )
            return world

        def reset_world_at(self, env_index: int | None = None) -> None:
            world = self.world
            rows = world.batch_dim if env_index is None else 1
            for agent in world.agents:
                pos = torch.empty((rows, 2), device=world.device).uniform_(-1.0, 1.0)
                rot = torch.empty((rows, 1), device=world.device).uniform_(
                    -np.pi, np.pi
                )
                if env_index is not None:
                    pos, rot = pos[0], rot[0]
                agent.set_pos(pos, batch_index=env_index)
                agent.set_rot(rot, batch_index=env_index)

        def observation(self, agent: Agent) -> Any:
            state = agent.state
            return torch.cat((state.pos, state.vel, state.rot), dim=-1)

        def reward(self, agent: Agent) -> Any:
            return torch.zeros(self.world.batch_dim, device=self.world.device)

    return DiffDriveTeam


def _vmas_vector(batch: int, n: int, collide: bool) -> StepFn:
    import torch
    import vmas

    env = vmas.make_env(
        scenario=_vmas_scenario_class()(),
        num_envs=batch,
        device="cpu",
        continuous_actions=True,
        seed=SEED,
        max_steps=MAX_CYCLES,
        n_agents=n,
        collide=collide,
    )
    env.reset()
    gen = torch.Generator().manual_seed(SEED)
    actions = [
        [torch.rand((batch, 2), generator=gen) * 2.0 - 1.0 for _ in range(n)]
        for _ in range(4)
    ]

    def step(k: int) -> None:
        _, _, dones, _ = env.step(actions[k % 4])
        # VMAS leaves resetting to the caller; the time limit ends every env at once.
        if bool(dones.any()):
            env.reset()

    return step
