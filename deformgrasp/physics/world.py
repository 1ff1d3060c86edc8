"""A pybullet world for grasp trials: one DIRECT client, gravity off, its solver settings.

Owns: connecting, the solver settings every trial runs under, and disconnecting. Does not own
bodies or the protocol. pybullet clients are process-local; one world per object (a connect
costs ~10-15 ms here, against ~8 ms per trial) keeps objects independent.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import pybullet as pb


@dataclass(frozen=True)
class Solver:
    """time_step : s, the longest simulation step (pybullet's default 1/240)
    iterations : sequential-impulse solver iterations per step (pybullet's default is 50)
    max_grip_dv : m/s; the step is shortened for light objects so that one step of the grip
        force would change the object's speed by at most this: dt = min(time_step,
        max_grip_dv x mass / grip_force). What decides whether a light object squeezed
        between two pads stays put is this ratio, not the iteration count (measured by
        benchmarks/bench_grasp_sim.py: at 1/240 s a 1.3 g object under 5 N is blown out of
        the pads even at 150 iterations). None: always time_step.
    The slow reference setting of the benchmark is 150 iterations at half the default's step.
    """

    time_step: float = 1.0 / 240.0
    iterations: int = 20
    max_grip_dv: float | None = 4.0

    def for_object(self, mass: float, grip_force: float) -> Solver:
        """This setting with the step shortened for an object of `mass` kg (see max_grip_dv)."""
        if self.max_grip_dv is None or grip_force <= 0:
            return self
        dt = min(self.time_step, self.max_grip_dv * mass / grip_force)
        return dataclasses.replace(self, time_step=dt, max_grip_dv=None)


class World:
    """A DIRECT pybullet client with gravity off. Use as a context manager."""

    def __init__(self, solver: Solver = Solver()):
        self.solver = solver
        self.client = pb.connect(pb.DIRECT)
        # Gravity off (GraspGen): the tugs are the only load, so a grasp is judged by the
        # gripper alone, in every direction alike, and not by where "down" happens to be.
        pb.setGravity(0, 0, 0, physicsClientId=self.client)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=solver.time_step, numSolverIterations=solver.iterations, numSubSteps=0,
            # same pairs in the same order whatever was created or removed before: a trial's
            # result depends on the trial only
            deterministicOverlappingPairs=1, physicsClientId=self.client)


    def step(self, n: int = 1) -> None:
        for _ in range(n):
            pb.stepSimulation(physicsClientId=self.client)

    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
