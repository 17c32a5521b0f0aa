"""Wrist-camera rendering in a separate process, from snapshots of the physics state.

Why a process: MuJoCo's renderer holds the GIL for the whole frame (tens of milliseconds with
software OpenGL; measured: a 1 kHz loop in the same process then lags 56 ms at p99), so a render
thread would stall the physics thread. The physics thread copies the few arrays that define
what the camera sees (:func:`capture`, microseconds), a camera thread of the bridge ships them
to a worker process (``python -m peghole_sim_bridge.camera``) which rebuilds the kinematics on a
private ``MjData``, renders and sends the pixels back.

The worker exits when its pipe closes, so it cannot outlive the bridge (even a killed one).
numpy/mujoco only (no rclpy).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
from dataclasses import dataclass
from multiprocessing.connection import Connection, Pipe

import mujoco
import numpy as np

#: Niceness added to the render process (it yields the CPU to the physics).
RENDER_NICENESS = 10


@dataclass(frozen=True)
class CameraSnapshot:
    """Copy of the state the wrist camera sees at one physics step.

    Attributes
    ----------
    model : mujoco.MjModel
        The cell's model at that step (it changes when a reset loads another shape).
    qpos, mocap_pos, mocap_quat : numpy.ndarray
        Copies of the corresponding ``MjData`` arrays.
    stamp_ns : int
        Wall-clock time of the step (ns), used as the image stamp.
    """

    model: mujoco.MjModel
    qpos: np.ndarray
    mocap_pos: np.ndarray
    mocap_quat: np.ndarray
    stamp_ns: int


def capture(model: mujoco.MjModel, data: mujoco.MjData, stamp_ns: int) -> CameraSnapshot:
    """Copy what the camera needs from the live state (call while holding the cell's lock)."""
    return CameraSnapshot(model, data.qpos.copy(), data.mocap_pos.copy(), data.mocap_quat.copy(), int(stamp_ns))


class OffscreenCamera:
    """Renders states of a model from a named MuJoCo camera, in the calling process.

    Create, use and close it on one thread (the OpenGL context belongs to the thread that made
    it). The renderer is rebuilt when the model changes.

    Parameters
    ----------
    camera_name : str
        Camera name in the model ("wrist_camera").
    width, height : int
        Image size in pixels.
    """

    def __init__(self, camera_name: str, width: int, height: int):
        if width <= 0 or height <= 0:
            raise ValueError(f"image size must be positive, got {width}x{height}")
        self.camera_name = camera_name
        self.width, self.height = int(width), int(height)
        self._model: mujoco.MjModel | None = None
        self._data: mujoco.MjData | None = None
        self._renderer: mujoco.Renderer | None = None

    def set_model(self, model: mujoco.MjModel) -> None:
        """Use ``model`` from now on (rebuilds the renderer)."""
        self.close()
        self._model = model
        self._data = mujoco.MjData(model)
        self._renderer = mujoco.Renderer(model, self.height, self.width)

    def render(self, qpos: np.ndarray, mocap_pos: np.ndarray, mocap_quat: np.ndarray) -> np.ndarray:
        """Return the (height, width, 3) uint8 image of the given state of the current model."""
        if self._model is None:
            raise RuntimeError("OffscreenCamera.render called before set_model")
        d = self._data
        d.qpos[:] = qpos
        d.mocap_pos[:] = mocap_pos
        d.mocap_quat[:] = mocap_quat
        # Positions of bodies, geoms and cameras are all the renderer needs.
        mujoco.mj_kinematics(self._model, d)
        mujoco.mj_camlight(self._model, d)
        self._renderer.update_scene(d, camera=self.camera_name)
        return self._renderer.render().copy()

    def close(self) -> None:
        """Release the renderer (and its OpenGL context)."""
        if self._renderer is not None:
            self._renderer.close()
        self._renderer = None
        self._model = None
        self._data = None


class CameraWorker:
    """Client side of the render process: send snapshots, receive images.

    Parameters
    ----------
    camera_name : str
        Camera name in the model.
    width, height : int
        Image size in pixels.
    """

    def __init__(self, camera_name: str, width: int, height: int):
        self.width, self.height = int(width), int(height)
        self._conn, child_conn = Pipe(duplex=True)
        self._model_sent: mujoco.MjModel | None = None
        cmd = [sys.executable, "-m", "peghole_sim_bridge.camera", "--fd", str(child_conn.fileno()),
               "--camera", camera_name, "--width", str(self.width), "--height", str(self.height)]
        env = dict(os.environ)
        # Software OpenGL (llvmpipe) would otherwise spread each frame over every core in
        # bursts; one thread at low priority keeps the camera from stealing the physics' CPU.
        env.setdefault("LP_NUM_THREADS", "1")
        self.process = subprocess.Popen(cmd, pass_fds=(child_conn.fileno(),), env=env, stdin=subprocess.DEVNULL)
        child_conn.close()  # the child holds its end; ours closing lets the child see EOF if we die

    def render(self, snapshot: CameraSnapshot, timeout_s: float = 5.0) -> np.ndarray:
        """Render ``snapshot`` in the worker; return the (height, width, 3) uint8 image.

        Raises
        ------
        TimeoutError
            When the worker does not answer within ``timeout_s``.
        RuntimeError
            When the worker reports an error or has exited.
        """
        if self.process.poll() is not None:
            raise RuntimeError(f"camera worker exited with code {self.process.returncode}")
        if snapshot.model is not self._model_sent:
            self._conn.send(("model", snapshot.model))
            self._model_sent = snapshot.model
        self._conn.send(("render", snapshot.qpos, snapshot.mocap_pos, snapshot.mocap_quat))
        if not self._conn.poll(timeout_s):
            raise TimeoutError(f"camera worker gave no image within {timeout_s:g} s")
        reply = self._conn.recv_bytes()
        expected = self.width * self.height * 3
        if len(reply) != expected:
            raise RuntimeError(f"camera worker error: {reply[:500].decode(errors='replace')}")
        return np.frombuffer(reply, dtype=np.uint8).reshape(self.height, self.width, 3)

    def close(self, timeout_s: float = 3.0) -> None:
        """Ask the worker to exit, wait for it, kill it if it does not."""
        try:
            self._conn.send(None)
        except (OSError, ValueError):
            pass
        self._conn.close()
        try:
            self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout_s)


def _serve(conn: Connection, camera: OffscreenCamera) -> None:
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return  # the bridge is gone
        if message is None:
            return
        try:
            if message[0] == "model":
                camera.set_model(message[1])
            elif message[0] == "render":
                conn.send_bytes(camera.render(*message[1:]).tobytes())
            else:
                conn.send_bytes(f"unknown request {message[0]!r}".encode())
        except (BrokenPipeError, EOFError):
            return
        except Exception as exc:  # report to the bridge, which logs it
            conn.send_bytes(f"{type(exc).__name__}: {exc}".encode())


def main(argv: list[str] | None = None) -> int:
    """Entry point of the render process (started by :class:`CameraWorker`)."""
    parser = argparse.ArgumentParser(description="wrist camera render worker of the sim bridge")
    parser.add_argument("--fd", type=int, required=True, help="file descriptor of the pipe to the bridge")
    parser.add_argument("--camera", default="wrist_camera")
    parser.add_argument("--width", type=int, required=True)
    parser.add_argument("--height", type=int, required=True)
    args = parser.parse_args(argv)
    # Frames may come late; physics steps may not: render at a lower CPU priority.
    os.nice(RENDER_NICENESS)
    conn = Connection(args.fd)
    camera = OffscreenCamera(args.camera, args.width, args.height)
    try:
        _serve(conn, camera)
    except KeyboardInterrupt:
        pass  # Ctrl-C reaches the whole process group; the bridge shuts down on its own
    finally:
        camera.close()
        conn.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
