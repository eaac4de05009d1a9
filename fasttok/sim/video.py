"""MP4s of episodes: MuJoCo offscreen rendering, written with opencv-python-headless.

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when it is first
imported: ``egl`` on a GPU machine, ``osmesa`` on a CPU machine (Debian's
``libosmesa6``, which ``make`` installs when run as root). When ``MUJOCO_GL``
is unset and MuJoCo is not yet imported, :func:`require_renderer` tries egl,
then osmesa, each in a child process, and sets the first that renders; when
none does, it raises one :class:`RenderError` line saying how to fix it.
Each frame shows the queue length (a bar and a number), the pauses so far, a
green border on the ticks a chunk lands, an amber one while the robot waits
or pauses. About 50 ms a frame at 320×320 through OSMesa.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from fasttok.errors import FasttokError, require_extra

BACKENDS = ("egl", "osmesa")
CAMERA = "corner2"
_PROBE = (
    "import mujoco\n"
    "m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=\"1\"/></worldbody></mujoco>')\n"
    "r = mujoco.Renderer(m, 16, 16); r.update_scene(mujoco.MjData(m)); r.render(); r.close()\n"
)
_FIX = ("on a CPU machine install Debian's libosmesa6 (`make` does it as root, or `apt-get install libosmesa6`) "
        "and set MUJOCO_GL=osmesa; on a GPU machine set MUJOCO_GL=egl; or drop --video")


class RenderError(FasttokError):
    """No MuJoCo offscreen renderer works in this environment."""


def _backend_env(backend: str) -> dict[str, str]:
    env = dict(os.environ, MUJOCO_GL=backend)
    if backend in ("osmesa", "egl"):
        env["PYOPENGL_PLATFORM"] = backend
    return env


def _probe(backend: str) -> str | None:
    """None when ``backend`` renders in a child process, else the last line of its error."""
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE], env=_backend_env(backend), capture_output=True,
                             text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return str(exc)
    if res.returncode == 0:
        return None
    lines = [ln.strip() for ln in (res.stderr or res.stdout).splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit code {res.returncode}"


_VERIFIED: list[str] = []


def require_renderer() -> str:
    """Make sure MuJoCo can render offscreen here; returns the backend (raises :class:`RenderError`).

    Checked once per process.
    """
    import importlib.util

    if _VERIFIED:
        return _VERIFIED[0]

    if importlib.util.find_spec("mujoco") is None:  # not imported: importing fixes the GL backend
        require_extra("sim", "mujoco")
    if "cv2" not in sys.modules:
        try:
            import cv2  # noqa: F401
        except ImportError:
            raise RenderError("--video needs opencv-python-headless", hint="pip install 'fasttok[sim]'") from None
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if "mujoco" in sys.modules:  # the backend is fixed already: try it here
        try:
            _render_once()
        except Exception as exc:  # noqa: BLE001 - any GL failure means no renderer
            raise RenderError(f"MuJoCo cannot render offscreen here (MUJOCO_GL={chosen or 'unset'}: "
                              f"{type(exc).__name__}: {str(exc).strip().splitlines()[-1] if str(exc).strip() else ''})",
                              hint=_FIX) from None
        _VERIFIED.append(chosen or "default")
        return _VERIFIED[0]
    tried = [chosen] if chosen else list(BACKENDS)
    errors = []
    for backend in tried:
        why = _probe(backend)
        if why is None:
            os.environ.update({k: v for k, v in _backend_env(backend).items() if k in ("MUJOCO_GL", "PYOPENGL_PLATFORM")})
            _VERIFIED.append(backend)
            return backend
        errors.append(f"{backend}: {why}")
    raise RenderError(f"no MuJoCo offscreen renderer works here ({'; '.join(errors)})", hint=_FIX)


def _render_once() -> None:
    import mujoco

    m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size="1"/></worldbody></mujoco>')
    r = mujoco.Renderer(m, 16, 16)
    try:
        r.update_scene(mujoco.MjData(m))
        r.render()
    finally:
        r.close()


class EpisodeVideo:
    """Streams the frames of one episode (a ``run_episode`` ``on_step`` callback) into an MP4; :meth:`close` finishes it."""

    def __init__(self, sim: Any, path: str | Path, size: int = 320, title: str = "") -> None:
        import mujoco

        self.sim = sim
        self.path = Path(path)
        self.size = int(size)
        self.title = title
        self.renderer = mujoco.Renderer(sim.env.model, self.size, self.size)
        names = [sim.env.model.camera(i).name for i in range(sim.env.model.ncam)]
        self.camera = CAMERA if CAMERA in names else -1
        self.pauses = 0
        self.max_queue = 1
        self.n_frames = 0
        import cv2

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.stem}.tmp.mp4")
        self.writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(sim.fps),
                                      (self.size, self.size))
        if not self.writer.isOpened():
            self.renderer.close()
            raise RenderError(f"OpenCV cannot write {self.path}", hint="check the --video directory")

    def on_step(self, info: Any) -> None:
        import cv2

        self.renderer.update_scene(self.sim.env.data, camera=self.camera)
        frame = np.ascontiguousarray(self.renderer.render()[::-1, ::-1])  # corner2 renders upside down
        if info.noop and not info.waiting:
            self.pauses += 1
        qlen = len(info.queue)
        self.max_queue = max(self.max_queue, qlen)
        bgr = cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)
        color = (60, 200, 60) if info.arrived else (0, 170, 255) if info.noop else None
        if color is not None:
            cv2.rectangle(bgr, (0, 0), (self.size - 1, self.size - 1), color, 6)
        font, scale = cv2.FONT_HERSHEY_SIMPLEX, max(0.35, self.size / 800)
        lines = [self.title, f"t={info.t}  queue={qlen}  pauses={self.pauses}"]
        if info.waiting:
            lines.append("waiting for the first chunk")
        elif info.noop:
            lines.append("pause (queue empty)")
        if info.arrived:
            lines.append("chunk arrived")
        for k, text in enumerate(lines):
            cv2.putText(bgr, text, (8, int(18 + k * 40 * scale)), font, scale, (255, 255, 255), 1, cv2.LINE_AA)
        bar = int((self.size - 16) * qlen / max(self.max_queue, 1))
        cv2.rectangle(bgr, (8, self.size - 14), (8 + bar, self.size - 6), (255, 200, 0), -1)
        self.writer.write(bgr)
        self.n_frames += 1

    def close(self) -> Path:
        """Finish the MP4 (written to a temporary file, renamed into place) and free the renderer."""
        self.renderer.close()
        self.writer.release()
        os.replace(self._tmp, self.path)
        return self.path
