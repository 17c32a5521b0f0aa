"""A real Cell with one injected fault, for testing the bridge's PhysicsError path over topics.

The real cell's guards (torque-limited servo, contact model) keep it from failing on command,
so this drop-in raises the cell's own PhysicsError from ``step`` once wrist_3 has been commanded
more than ``FAULT_OFFSET_RAD`` past its reset pose: a deterministic stand-in for instability.
Everything else is the real MuJoCo cell.
"""
import numpy as np

from peghole_sim_bridge.cell import (  # noqa: F401  (the bridge takes CellConfig etc. from here)
    DEFAULT_CELL_YAML,
    JOINT_LOWER,
    JOINT_UPPER,
    Cell,
    CellConfig,
    CommandRejected,
    PhysicsError,
)

FAULT_OFFSET_RAD = 0.05


class FaultyCell(Cell):
    def reset(self, *args, **kwargs):
        info = super().reset(*args, **kwargs)
        self._fault_at = float(info.q_start[5]) + FAULT_OFFSET_RAD
        return info

    def step(self, n: int = 1) -> None:
        super().step(n)
        if float(np.asarray(self.last_command)[5]) > self._fault_at:
            raise PhysicsError(f"injected instability at t={self.time:.3f}s (test fault)")
