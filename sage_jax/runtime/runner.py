"""Wire the runtime together: ``run(RunConfig) -> RunResult`` (what ``python -m sage_jax.run_robot`` calls).

Order: load the policy (compiled at load) -> connect the robot -> start the camera -> warm up the
policy on real observations (the arm has not moved) -> start the servo thread holding the current
pose -> run the policy loop (in its own thread; the main thread only waits, so SIGINT/SIGTERM are
handled at once) -> on finish or fault the servo thread sends servoStop -> stopScript and
disconnect -> finalise the recording -> exit code (0 clean, else ``safety.FAULT_EXIT_CODES``).

Objects (policy, backend, camera, env) can be passed in, which is how tests drive it.
"""

from __future__ import annotations

import dataclasses
import signal
import sys
import threading
import time
import traceback
from typing import Any, Optional, Sequence

import numpy as np

from sage_jax.runtime import safety
from sage_jax.runtime.camera import OpenCVCamera, SimCamera
from sage_jax.runtime.policy_loop import EpisodeResult, PolicyLoop, PolicyLoopConfig
from sage_jax.runtime.safety import RuntimeFault, SafetyLimits
from sage_jax.runtime.servo_loop import ServoLoop
from sage_jax.runtime.supervisor import Supervisor


@dataclasses.dataclass
class RunConfig:
    checkpoint: Optional[str] = None
    robot: str = "sim"  # ur5 | sim
    robot_ip: str = "127.0.0.1"
    camera: str = "sim"  # device index/path, or "sim"
    frequency: float = 0.0  # 0 = the policy's spec.fps
    max_duration: float = 60.0  # s per episode
    dry_run: bool = False
    inject_states: Sequence[int] = ()  # one episode per entry (-1 = no injection); empty = one plain episode
    record: Optional[str] = None
    servo_frequency: float = 0.0  # 0 = the controller's (ur5) / 125 Hz (sim)
    lookahead: float = 0.1
    gain: float = 300.0
    pacing: str = "rtde"
    workspace_low: Optional[Sequence[float]] = None
    workspace_high: Optional[Sequence[float]] = None
    max_pos_speed: Optional[float] = None
    max_rot_speed: Optional[float] = None
    workspace_tolerance: Optional[float] = None
    inference_budget: float = 0.0  # s; 0 = one control period
    max_frame_age: float = 0.0  # s; 0 = three control periods
    steps_per_chunk: int = 0  # 0 = spec.n_action_steps
    temporal_ensemble: float = 0.0
    warmup_steps: int = 3
    gripper_do: int = 0
    gripper_tool_do: bool = False
    gripper_open_width: float = 0.08
    gripper_closed_width: float = 0.0
    sim_task: Optional[str] = None  # default: the policy's task
    sim_seed: int = 0
    emulate: bool = False  # ur5 only: start an emulated controller at robot_ip backed by a sim env
    camera_latency: float = 0.0
    watchdog_hz: float = 10.0  # ur5: setWatchdog frequency (0 = off)
    rt_priority: int = 0  # SCHED_FIFO priority of the servo thread (0 = normal scheduling)
    servo_process: bool = True  # ur5: run the servo loop in its own process (False: a thread of this one)
    switch_interval: float = 0.0005  # sys.setswitchinterval while running (GIL hand-over latency)
    guidance_scale: Optional[float] = None  # CFG w; None = the checkpoint's
    guidance_min_noise: Optional[float] = None  # guided share of the denoising chain; None = the checkpoint's
    inference_steps: Optional[int] = None  # denoising steps per chunk; None = the checkpoint's
    weights_dtype: str = "float32"  # noise predictor conv weights at inference ('bfloat16', 'int8': faster chunks on CPU)
    ensemble_combine: str = "mean_epsilon"  # a comma-separated checkpoint: how its members make one chunk


@dataclasses.dataclass
class RunResult:
    exit_code: int
    message: str
    fault_kind: Optional[str] = None
    episodes: list = dataclasses.field(default_factory=list)  # EpisodeResult as dicts
    recorded: list = dataclasses.field(default_factory=list)  # dataset episode ids
    fault_time: Optional[float] = None
    stop_sent_at: Optional[float] = None
    stop_returned_at: Optional[float] = None
    stop_ack: Optional[bool] = None
    shutdown: list = dataclasses.field(default_factory=list)
    servo_periods_ms: Optional[np.ndarray] = None
    servo_cycle_ms: dict = dataclasses.field(default_factory=dict)  # per-cycle ms in check() and servo()
    servo_rt_status: str = ""
    warmup_ms: list = dataclasses.field(default_factory=list)

    @property
    def time_to_stop(self) -> Optional[float]:
        if self.fault_time is None or self.stop_sent_at is None:
            return None
        return self.stop_sent_at - self.fault_time

    def summary(self) -> dict:
        d = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("servo_periods_ms", "servo_cycle_ms")}
        for ep in d["episodes"]:
            for key in ("latencies_ms", "chunk_latencies_ms", "stages"):
                ep.pop(key, None)
        return d


class _Signals:
    """SIGINT/SIGTERM -> a fault on the supervisor (main thread only); restores the old handlers."""

    def __init__(self, supervisor: Supervisor):
        self.sup = supervisor
        self._old = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig, kind in ((signal.SIGINT, "sigint"), (signal.SIGTERM, "sigterm")):
                self._old[sig] = signal.signal(sig, lambda s, f, kind=kind: self.sup.raise_fault(
                    RuntimeFault(kind, f"received {signal.Signals(s).name}: stopping the arm")))
        return self

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


def _validate(cfg: RunConfig, injected_scene: bool = False) -> None:
    """Flag checks that need nothing loaded (so a typo fails in milliseconds, naming the flag)."""
    if cfg.robot not in ("ur5", "sim"):
        raise ValueError(f"--robot: {cfg.robot!r}, expected 'ur5' or 'sim'")
    if cfg.robot == "ur5":
        from sage_jax.runtime.backends.ur5 import check_servo_params

        check_servo_params(cfg.lookahead, cfg.gain, cfg.servo_frequency)
    if cfg.emulate and cfg.robot != "ur5":
        raise ValueError("--emulate: only with --robot ur5 (it starts an emulated UR controller at --robot_ip)")
    if cfg.camera == "sim" and not (cfg.robot == "sim" or cfg.emulate or cfg.dry_run or injected_scene):
        raise ValueError("--camera sim: renders a simulated scene, so it needs --robot sim, --emulate or --dry_run; "
                         "for a real camera give a device index like --camera 0")
    if cfg.max_duration <= 0:
        raise ValueError(f"--max_duration: {cfg.max_duration} s, expected > 0")
    if cfg.watchdog_hz < 0:
        raise ValueError(f"--watchdog_hz: {cfg.watchdog_hz}, expected >= 0 (0 = off)")
    if not 0 <= cfg.rt_priority <= 99:
        raise ValueError(f"--rt_priority: {cfg.rt_priority}, expected 0 (off) to 99")
    if cfg.temporal_ensemble < 0:
        raise ValueError(f"--temporal_ensemble: {cfg.temporal_ensemble}, expected >= 0 (0 = off)")
    from sage_jax.policy_api import check_sampling_overrides
    check_sampling_overrides(cfg.guidance_scale, cfg.inference_steps, prefix="--",
                             guidance_min_noise=cfg.guidance_min_noise)
    from sage_jax.models.precision import check_weights_dtype
    check_weights_dtype(cfg.weights_dtype, name="--weights_dtype")
    from sage_jax.policy_api import check_ensemble_combine
    check_ensemble_combine(cfg.ensemble_combine, name="--ensemble_combine")


def _load_policy(cfg: RunConfig):
    """One checkpoint directory, or a comma-separated list of them: a seed ensemble (`EnsemblePolicy`)."""
    if not cfg.checkpoint:
        raise ValueError("--checkpoint: required (a checkpoint directory written by sage_jax.train, or a "
                         "comma-separated list of them)")
    try:
        from sage_jax.policy_ensemble import load_policy
    except ImportError as e:
        raise ValueError(f"--checkpoint: cannot load policies, sage_jax.policy is missing ({e})") from e
    try:
        return load_policy(cfg.checkpoint, combine=cfg.ensemble_combine, guidance_scale=cfg.guidance_scale,
                           inference_steps=cfg.inference_steps, weights_dtype=cfg.weights_dtype,
                           guidance_min_noise=cfg.guidance_min_noise)
    except Exception as e:  # noqa: BLE001 -- a bad checkpoint is a configuration error
        msg = str(e) if "--checkpoint" in str(e) else f"--checkpoint {cfg.checkpoint}: could not load the policy: {e}"
        raise ValueError(msg) from e


def _checkpoint_limits(checkpoint: str, robot: dict) -> SafetyLimits | None:
    """One checkpoint's limits: its runtime.json 'safety', else its config.robot (``robot``), else None."""
    base = safety.load_checkpoint_limits(checkpoint)
    if base is None and robot:
        where = f"--checkpoint {checkpoint} config.robot"
        try:
            base = SafetyLimits.from_mapping({
                "workspace_low": robot["workspace_low"], "workspace_high": robot["workspace_high"],
                **({"max_pos_speed": float(robot["max_linear_speed"])} if "max_linear_speed" in robot else {}),
                **({"max_rot_speed": float(robot["max_angular_speed"])} if "max_angular_speed" in robot else {})},
                where)
        except KeyError as e:
            raise ValueError(f"{where}: missing key {e}") from e
    return base


def _policy_limits(cfg: RunConfig, policy) -> SafetyLimits | None:
    """The checkpoint's limits; an ensemble's members must bring the same ones (or none), else a ValueError
    that shows both: the arm is never driven by the limits of one member picked silently."""
    if not cfg.checkpoint:
        return None
    from sage_jax.policy_ensemble import checkpoint_names

    names = checkpoint_names(cfg.checkpoint)
    robots = getattr(policy, "member_robot_limits", None)
    if robots is None or len(robots) != len(names):  # one checkpoint, or a policy given to run() directly
        robots = [getattr(policy, "robot_limits", None)] * len(names)
    limits = [_checkpoint_limits(name, dict(robot or {})) for name, robot in zip(names, robots)]
    for name, other in zip(names[1:], limits[1:]):
        if other != limits[0]:
            raise ValueError(f"--checkpoint: ensemble member {name} brings other safety limits than {names[0]} "
                             f"(runtime.json 'safety', else config.robot); write the same 'safety' into each "
                             f"member's runtime.json:\n  {names[0]}: {limits[0]}"
                             f"\n  {name}: {other}")
    return limits[0]


def _limits(cfg: RunConfig, policy, env=None) -> SafetyLimits:
    """Flags > the checkpoint's runtime.json 'safety' > the checkpoint's config.robot > (sim only) the env's box."""
    base = _policy_limits(cfg, policy)
    overrides = dict(max_pos_speed=cfg.max_pos_speed, max_rot_speed=cfg.max_rot_speed,
                     workspace_tolerance=cfg.workspace_tolerance)
    if base is None and cfg.workspace_low is None and cfg.robot == "sim":
        ws = getattr(env, "workspace", None) if env is not None else None
        if ws is not None:
            return safety.merge_limits(None, workspace_low=ws[0], workspace_high=ws[1], **overrides)
    return safety.merge_limits(base, workspace_low=cfg.workspace_low, workspace_high=cfg.workspace_high, **overrides)


def _shutdown_with_timeout(backend, timeout: float = 10.0) -> list:
    out: list = []
    th = threading.Thread(target=lambda: out.extend(backend.shutdown()), name="shutdown", daemon=True)
    th.start()
    th.join(timeout)
    if th.is_alive():
        out.append(f"shutdown did not finish within {timeout:.0f} s")
    return out


def run(cfg: RunConfig, *, policy=None, backend=None, camera=None, env=None, emulator=None,
        log=print) -> RunResult:
    """Run the robot; never raises for runtime faults (they become the exit code and message)."""
    t_setup = time.monotonic()
    started: list = []  # cleanup stack
    sup = Supervisor()  # from the start, so SIGINT/SIGTERM during setup also exit cleanly
    signals = _Signals(sup).__enter__()
    servo: Optional[ServoLoop] = None
    recorder = None
    result = RunResult(1, "not started")
    old_switch = sys.getswitchinterval()
    try:
        _validate(cfg, injected_scene=camera is not None or emulator is not None)
        if policy is None:
            policy = _load_policy(cfg)
        spec = policy.spec
        camera_name = next(iter(spec.cameras))
        hw = tuple(spec.cameras[camera_name])[:2]
        frequency = cfg.frequency or float(spec.fps)
        if not 0 < frequency <= 100:
            raise ValueError(f"--frequency: {frequency} Hz out of range (0, 100]")
        if abs(frequency - spec.fps) > 1e-6:
            log(f"warning: --frequency {frequency:g} Hz differs from the policy's training rate {spec.fps:g} Hz")
        from sage_jax.policy_api import check_steps_per_chunk
        steps_per_chunk = check_steps_per_chunk(cfg.steps_per_chunk, spec)
        budget = cfg.inference_budget or 1.0 / frequency
        max_age = cfg.max_frame_age or 3.0 / frequency
        for s in cfg.inject_states:
            if not -1 <= int(s) < spec.num_stages:
                raise ValueError(f"--inject_states: stage {s} out of range [-1, {spec.num_stages}) for stages "
                                 f"{list(spec.stage_names)}")

        # ---- robot, sim scene, camera
        if cfg.robot == "sim" or (cfg.robot == "ur5" and cfg.emulate) or cfg.camera == "sim":
            if env is None and (backend is None or cfg.camera == "sim"):
                env = _make_env(cfg, spec, hw)
        if backend is None:
            backend = _make_backend(cfg, env, emulator_box := [])
            if emulator_box:
                emulator = emulator_box[0]
                started.append(("emulator", emulator.stop))
        members = getattr(policy, "members", 1)
        log(f"robot: {backend.name} at {cfg.robot_ip if backend.name == 'ur5' else 'in-process'}; "
            f"policy: {spec.describe()}"
            + (f"; a seed ensemble of {members} trainings ({policy.combine})" if members > 1 else ""))
        started.append(("backend", None))  # shutdown() copes with half-made connections
        backend.connect()
        state0 = backend.state()
        limits = _limits(cfg, policy, env)
        log(f"safety: box low={list(limits.workspace_low)} high={list(limits.workspace_high)} "
            f"max_pos_speed={limits.max_pos_speed} m/s max_rot_speed={limits.max_rot_speed} rad/s")
        if camera is None:
            camera = _make_camera(cfg, hw, camera_name, backend, env, emulator, frequency)
        camera.start()
        started.append(("camera", camera.stop))

        _abort_if_stopping(sup)
        sup.max_frame_age, sup.inference_budget = max_age, budget
        loop_cfg = PolicyLoopConfig(frequency=frequency, steps_per_chunk=steps_per_chunk, inference_budget=budget,
                                    max_frame_age=max_age, max_duration=cfg.max_duration,
                                    temporal_ensemble=cfg.temporal_ensemble, camera_name=camera_name,
                                    action_dt=1.0 / float(spec.fps))
        if cfg.record:
            from sage_jax.runtime.recorder import EpisodeRecorder
            recorder = EpisodeRecorder(cfg.record, task=spec.task, fps=frequency, stage_names=spec.stage_names,
                                       cameras=spec.cameras, camera_name=camera_name,
                                       metadata={"source": "run_robot", "robot": backend.name}, log=log)
            result.recorded.extend(recorder.recovered)
        make_servo = getattr(backend, "servo_loop", None)  # a backend whose servo loop runs in its own process
        servo = (make_servo(limits, sup, cfg.rt_priority) if make_servo is not None
                 else ServoLoop(backend, limits, sup, rt_priority=cfg.rt_priority))
        if getattr(backend, "pacing_note", ""):
            log(f"note: {backend.pacing_note}")
        loop = PolicyLoop(policy, backend, camera, servo, sup, loop_cfg, recorder=recorder, log=log)

        # ---- warm up before anything moves
        _abort_if_stopping(sup)
        lat = loop.warm_up(cfg.warmup_steps)
        result.warmup_ms = [round(1e3 * x, 2) for x in lat]
        log(f"warm-up: policy step {', '.join(f'{1e3 * x:.1f}' for x in lat)} ms (budget {1e3 * budget:.0f} ms); "
            f"setup {time.monotonic() - t_setup:.1f} s")
        if lat[-1] > budget:
            raise RuntimeFault("inference_over_budget",
                               f"warm-up policy step took {1e3 * lat[-1]:.0f} ms, over the budget of "
                               f"{1e3 * budget:.0f} ms (--inference_budget); the arm was not moved")
        if cfg.dry_run:
            log("dry run: computing and logging, the arm will not move")

        sys.setswitchinterval(cfg.switch_interval)
        sup.camera = camera
        episodes = [int(s) for s in cfg.inject_states] or [-1]
        _abort_if_stopping(sup)
        state = backend.state()
        servo.start(np.concatenate([state.tcp_pose, [state.gripper_width]]))
        for i, inject in enumerate(episodes):
            if sup.stopping:
                break
            if i > 0:
                _next_episode(backend, camera, servo, sup, state0, limits, log)
            ep = _run_episode_thread(loop, sup, None if inject < 0 else inject, recorder,
                                     {"inject_stage": inject, "episode_in_run": i, "robot": backend.name,
                                      "dry_run": cfg.dry_run}, result, log)
            result.episodes.append(dataclasses.asdict(ep))
        sup.finish("all episodes done")
        servo.join(timeout=5.0)
    except RuntimeFault as f:
        sup.raise_fault(f)
    except ValueError as e:
        if sup.raise_fault(RuntimeFault("config", str(e))):
            result.exit_code, result.message, result.fault_kind = 2, f"configuration error: {e}", "config"
    except KeyboardInterrupt:  # SIGINT before the handler was in place
        sup.raise_fault(RuntimeFault("sigint", "received SIGINT: stopping the arm"))
    except BaseException as e:  # noqa: BLE001 -- every exit path stops the arm
        log(traceback.format_exc())
        sup.raise_fault(RuntimeFault("exception", f"{type(e).__name__}: {e}"))
    finally:
        try:
            sup.finish("shutdown")
            if servo is not None:
                if not servo.join(timeout=5.0):
                    log("servo thread did not stop within 5 s")
                result.stop_sent_at, result.stop_returned_at = servo.stop_sent_at, servo.stop_returned_at
                result.stop_ack = servo.stop_ack
                result.servo_periods_ms = 1e3 * servo.periods()
                result.servo_cycle_ms = {k: 1e3 * v for k, v in servo.cycle_times().items()}
                result.servo_rt_status = getattr(servo, "rt_status", "")
            result.fault_time = sup.fault_time
            if sup.fault is not None and sup.fault.kind == "config":
                result.exit_code, result.fault_kind = 2, "config"
                result.message = f"configuration error: {sup.fault.message}"
            elif sup.fault is not None:
                result.exit_code, result.message, result.fault_kind = (sup.fault.exit_code, str(sup.fault),
                                                                      sup.fault.kind)
            else:
                if result.fault_kind is None:
                    result.exit_code, result.message = 0, "finished: " + "; ".join(
                        e["end_reason"] for e in result.episodes)
            if backend is not None and any(n == "backend" for n, _ in started):
                result.shutdown = _shutdown_with_timeout(backend)
            for name, stop in reversed(started):
                if stop is not None:
                    try:
                        stop()
                    except Exception as e:
                        log(f"{name}: stop failed: {e}")
        finally:
            sys.setswitchinterval(old_switch)
            signals.__exit__(None, None, None)  # only now: a second Ctrl-C cannot interrupt the shutdown
    log(("OK " if result.exit_code == 0 else f"EXIT {result.exit_code} ") + result.message)
    if result.time_to_stop is not None and result.exit_code != 0:
        log(f"servoStop sent {1e3 * result.time_to_stop:.1f} ms after the fault (acknowledged={result.stop_ack}); "
            f"shutdown: {', '.join(result.shutdown)}")
    return result


def _abort_if_stopping(sup: Supervisor) -> None:
    """Between setup steps: a signal that came in meanwhile ends the run before anything moves."""
    if sup.fault is not None:
        raise sup.fault


def _run_episode_thread(loop: PolicyLoop, sup: Supervisor, inject, recorder, info, result: RunResult,
                        log) -> EpisodeResult:
    """The policy loop in its own thread; the main thread waits (and so handles signals at once)."""
    box: dict[str, Any] = {}

    def body():
        try:
            box["ep"] = loop.run_episode(inject)
        except RuntimeFault as f:
            sup.raise_fault(f)
        except BaseException as e:  # noqa: BLE001
            box["trace"] = traceback.format_exc()
            sup.raise_fault(RuntimeFault("exception", f"policy loop: {type(e).__name__}: {e}"))

    if recorder is not None:
        recorder.begin(info)
    th = threading.Thread(target=body, name="policy-loop", daemon=True)
    th.start()
    while th.is_alive():
        th.join(timeout=0.01)
        if sup.stopping and th.is_alive():
            th.join(timeout=2.0)  # let the step in flight return; the servo thread has already stopped the arm
            break
    if "trace" in box:
        log(box["trace"])
    ep = box.get("ep") or EpisodeResult(end_reason=f"stopped: {sup.fault}" if sup.fault else "stopped")
    if recorder is not None:
        eid = recorder.end({**info, "end_reason": ep.end_reason, "task_status": ep.task_status,
                            "fault": str(sup.fault) if sup.fault else None})
        if eid is not None:
            result.recorded.append(eid)
            log(f"recorded {eid} ({ep.ticks} ticks) in {recorder.root}")
    return ep


def _wait_for_frame_after(camera, sup: Supervisor, since: float, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not sup.stopping and time.monotonic() < deadline:
        now = time.monotonic()
        if now - camera.age(now) >= since:
            return
        time.sleep(0.005)
    raise RuntimeFault("camera_stale", f"{camera.name}: no new frame within {timeout:g} s of the scene reset")


def _next_episode(backend, camera, servo: ServoLoop, sup: Supervisor, state0, limits: SafetyLimits,
                  log) -> None:
    """Between injected-stage episodes: reset the sim scene, or drive a real arm back to its start pose."""
    reset = getattr(backend, "reset_episode", None)
    if reset is not None:
        # The scene reset stalls rendering (and, through the scene lock, the servo cycle) for a moment while
        # the arm holds still: stale-frame checks pause until a frame newer than the reset arrives.
        watched, sup.camera = sup.camera, None
        try:
            call = getattr(camera, "call", None)  # a sim camera renders in its own thread: reset there
            pose = call(reset) if call is not None else reset()
            servo.rehome(pose)
            _wait_for_frame_after(camera, sup, time.monotonic(), timeout=10.0)
        finally:
            sup.camera = watched
        return
    start = np.concatenate([state0.tcp_pose, [state0.gripper_width]])
    now = time.monotonic()
    servo.schedule([now + 0.2], [start])
    deadline = now + 30.0
    while not sup.stopping and time.monotonic() < deadline:
        if np.linalg.norm(backend.state().tcp_pose[:3] - start[:3]) < 0.005:
            return
        time.sleep(0.05)
    log("warning: the arm did not reach its start pose within 30 s")


def _make_env(cfg: RunConfig, spec, hw):
    from sage_jax.sim import make_env

    env = make_env(cfg.sim_task or spec.task, seed=cfg.sim_seed, image_size=int(hw[0]))
    env.reset(seed=cfg.sim_seed)
    return env


def _make_backend(cfg: RunConfig, env, emulator_box: list):
    if cfg.robot == "sim":
        from sage_jax.runtime.backends.sim import SimBackend

        return SimBackend(env, servo_frequency=cfg.servo_frequency or 125.0, dry_run=cfg.dry_run)
    from sage_jax.runtime.backends.ur5 import UR5Backend
    from sage_jax.runtime.gripper import DigitalOutputGripper

    if cfg.emulate:
        from sage_jax.runtime import emulator as emu

        arm = emu.SimTaskArm(env)
        version = (5, 11, 0) if (cfg.servo_frequency or 125.0) > 125 else (3, 15, 8)
        em = emu.EmulatedController(cfg.robot_ip, arm=arm, version=version)
        em.start()
        emulator_box.append(em)

    task_status = (lambda: _env_status(env)) if env is not None else None
    if cfg.servo_process:
        from sage_jax.runtime.servo_process import UR5ProcessBackend

        return UR5ProcessBackend(cfg.robot_ip, servo_frequency=cfg.servo_frequency, lookahead=cfg.lookahead,
                                 gain=cfg.gain, dry_run=cfg.dry_run, pacing=cfg.pacing, watchdog_hz=cfg.watchdog_hz,
                                 gripper=dict(pin=cfg.gripper_do, tool=cfg.gripper_tool_do,
                                              open_width=cfg.gripper_open_width,
                                              closed_width=cfg.gripper_closed_width),
                                 task_status=task_status, rt_priority=cfg.rt_priority)

    def gripper(io, r):
        return DigitalOutputGripper(io, r, pin=cfg.gripper_do, tool=cfg.gripper_tool_do,
                                    open_width=cfg.gripper_open_width, closed_width=cfg.gripper_closed_width)

    return UR5Backend(cfg.robot_ip, servo_frequency=cfg.servo_frequency, lookahead=cfg.lookahead, gain=cfg.gain,
                      dry_run=cfg.dry_run, gripper_factory=gripper, pacing=cfg.pacing, watchdog_hz=cfg.watchdog_hz,
                      task_status=task_status)


def _env_status(env):
    from sage_jax.runtime.backends.base import TaskStatus

    stage, completed, failed, done = env.status()
    return TaskStatus(int(stage), int(completed), bool(failed), bool(done))


def _make_camera(cfg: RunConfig, hw, camera_name, backend, env, emulator, frequency):
    if cfg.camera == "sim":
        release = getattr(env, "close", None) if env is not None else None
        arm = getattr(emulator, "arm", None) if emulator is not None else None
        if arm is not None and hasattr(arm, "observe"):
            return SimCamera(arm.observe, hw, camera_name=camera_name, fps=2 * frequency, release=release)
        if hasattr(backend, "observe"):
            return SimCamera(backend.observe, hw, camera_name=camera_name, fps=2 * frequency, release=release)
        if env is not None and cfg.dry_run:
            return SimCamera(env.observe, hw, camera_name=camera_name, fps=2 * frequency, release=release)
        raise ValueError("--camera sim: renders the simulated scene of --robot sim or of the emulated controller "
                         "(--emulate); there is none here. Use a device index like --camera 0")
    return OpenCVCamera(cfg.camera, hw, fps=30.0, latency=cfg.camera_latency)
