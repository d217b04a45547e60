"""Runtime timing against the emulated UR controller: policy-step latency and servo period at 125 Hz
(CB3) and 500 Hz (e-Series), written to a JSON file.

    python launch/bench_runtime.py --out bench_runtime.json [--checkpoint DIR] [--seconds 8]

Each rate runs the ur5 backend (real ur_rtde 1.6.5 client) against ``EmulatedController`` on its
own loopback address, the arm being the MuJoCo push_buttons scene, the camera rendering it.  With
``--checkpoint`` the policy step is the real ``Policy`` (its latency and stage estimate; the
actions come from the scripted push_buttons oracle so the arm moves sensibly whatever the
checkpoint was trained on); without it, the scripted oracle alone (the runtime's own overhead).
The servo period is the time between successive servo-cycle starts (initPeriod) in the runtime;
the controller-side column is the time between successive servoL packages the emulator received.
``bare_loop_period_ms`` is the machine's floor: a loop doing nothing but wait for its next deadline
(sleeping, or spinning), alone in its own process at the same priority, right after each rate.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time

import numpy as np
from absl import app, flags

FLAGS = flags.FLAGS
flags.DEFINE_string("out", "bench_runtime.json", "Output JSON path.")
flags.DEFINE_string("checkpoint", None, "Optional checkpoint: time the real Policy.step.")
flags.DEFINE_float("seconds", 8.0, "Run time per rate.")
flags.DEFINE_list("rates", ["125", "500"], "Servo rates to measure (125 = CB3 emulator, 500 = e-Series).")
flags.DEFINE_enum("pacing", "rtde", ["rtde", "monotonic"], "Servo pacing.")
flags.DEFINE_integer("rt_priority", 10, "SCHED_FIFO priority of the servo thread (0 = off).")
flags.DEFINE_float("inference_budget", 0.5, "Policy-step budget (s) for the run; loose so a loaded machine completes "
                   "the measurement (the latency itself is what is reported).")
flags.DEFINE_float("max_frame_age", 1.0, "Camera frame age limit (s) for the run.")
flags.DEFINE_integer("rt_emulator", 20, "SCHED_FIFO priority for the emulated controller (its child process and "
                     "its arm-bridge thread here), standing in for a real controller's dedicated real-time CPU; "
                     "0 = leave it at normal priority (it then competes with every other job on the machine).")
flags.DEFINE_bool("servo_process", True, "Run the servo loop in its own process (the run_robot default); "
                  "--noservo_process measures the in-process servo thread.")
flags.DEFINE_bool("raw", False, "Also write every servo period (ms) and the per-cycle check/servoL times.")
flags.DEFINE_string("host_prefix", "127.0.0.", "Loopback prefix; rates use .150 and .151.")


def _stats(x) -> dict:
    x = np.asarray(x, float)
    if x.size == 0:
        return {"n": 0}
    return {"n": int(x.size), "p50": round(float(np.percentile(x, 50)), 3), "p99": round(float(np.percentile(x, 99)), 3),
            "max": round(float(x.max()), 3), "mean": round(float(x.mean()), 3)}


def _rt_emulator(em) -> str:
    import threading

    param = os.sched_param(FLAGS.rt_emulator)
    n, errors = 0, []
    tids = []
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{em.pid}/task")]
    except OSError as e:
        errors.append(str(e))
    tids += [t.native_id for t in threading.enumerate() if t.name == "emu-arm-bridge"]
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
            n += 1
        except OSError as e:
            errors.append(str(e))
    return f"SCHED_FIFO {FLAGS.rt_emulator} on {n} thread(s)" + (f"; errors: {errors[:2]}" if errors else "")


_BARE_LOOP = r"""
import os, sys, time, json
rate, seconds, rt, spin = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), sys.argv[4] == "spin"
if rt > 0:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt))
dt = 1.0 / rate
starts, deadline = [], time.monotonic()
end = deadline + seconds
while deadline < end:
    starts.append(time.monotonic())
    deadline += dt
    if not spin and deadline - time.monotonic() > 0.0004:
        time.sleep(deadline - time.monotonic() - 0.0003)
    while time.monotonic() < deadline:
        pass
print(json.dumps([1e3 * (b - a) for a, b in zip(starts, starts[1:])]))
"""


def machine_floor(rate: int, seconds: float) -> dict:
    """The period of a bare loop (nothing but sleep/spin to the next deadline) in its own process, at the
    servo thread's priority: what this machine's scheduler allows any servo loop here, measured alone."""
    import subprocess

    out = {}
    for mode in ("sleep", "spin"):
        p = subprocess.run([sys.executable, "-c", _BARE_LOOP, str(rate), str(seconds), str(FLAGS.rt_priority), mode],
                           capture_output=True, text=True, timeout=seconds + 30)
        out[mode] = _stats(json.loads(p.stdout)[10:]) if p.returncode == 0 else {"error": p.stderr[-300:]}
    return out


def bench_rate(rate: int, i: int, real_policy) -> dict:
    from sage_jax.runtime import emulator as emu
    from sage_jax.runtime.camera import SimCamera
    from sage_jax.runtime.runner import RunConfig, run
    from sage_jax.runtime.testing import ButtonsOraclePolicy, ProbePolicy
    from sage_jax.sim import make_env

    host = f"{FLAGS.host_prefix}{150 + i}"
    env = make_env("push_buttons", seed=0, image_size=96)
    env.reset(seed=0)
    arm = emu.SimTaskArm(env)
    version = (3, 15, 0) if rate <= 125 else (5, 11, 0)
    em = emu.EmulatedController(host, arm=arm, version=version).start()
    rt_note = _rt_emulator(em) if FLAGS.rt_emulator > 0 else "off"
    try:
        if real_policy is not None:
            policy = ProbePolicy(real_policy, env, lock=arm.lock)
        else:
            policy = ButtonsOraclePolicy(env, lock=arm.lock)
        hw = tuple(policy.spec.cameras["camera0"])[:2]
        camera = SimCamera(arm.observe, hw, fps=20.0, release=env.close)
        cfg = RunConfig(robot="ur5", robot_ip=host, camera="injected", max_duration=FLAGS.seconds,
                        workspace_low=(-0.8, -0.5, 0.02), workspace_high=(-0.1, 0.5, 0.5), pacing=FLAGS.pacing,
                        rt_priority=FLAGS.rt_priority, servo_process=FLAGS.servo_process, watchdog_hz=2.0, servo_frequency=float(rate),
                        inference_budget=FLAGS.inference_budget, max_frame_age=FLAGS.max_frame_age)
        load0 = os.getloadavg()
        res = run(cfg, policy=policy, camera=camera, emulator=em, log=lambda *a: None)
        load1 = os.getloadavg()
        t = np.array([e.t for e in em.events.events("servoL")])
    finally:
        em.stop()
    periods = res.servo_periods_ms[10:] if res.servo_periods_ms is not None else []
    ep = res.episodes[0] if res.episodes else {}
    nominal = 1e3 / rate
    out = {
        "emulator_version": ".".join(map(str, version)),
        "exit_code": res.exit_code, "message": res.message,
        "servo_period_ms": _stats(periods),
        "servo_period_nominal_ms": nominal,
        "servo_check_ms": _stats(res.servo_cycle_ms.get("check", [])[10:]),
        "servo_servoL_call_ms": _stats(res.servo_cycle_ms.get("servo", [])[10:]),
        "servo_rt_status": res.servo_rt_status,
        "servo_process": FLAGS.servo_process,
        "controller_servoL_interval_ms": _stats(np.diff(t)[10:] * 1e3 if len(t) > 11 else []),
        "policy_step_ms": _stats(ep.get("latencies_ms", [])),
        "policy_chunk_step_ms": _stats(ep.get("chunk_latencies_ms", [])),
        "warmup_ms": res.warmup_ms,
        "late_chunks": ep.get("late_chunks"), "dropped_actions": ep.get("dropped_actions"),
        "loadavg_before_after": [round(load0[0], 2), round(load1[0], 2)],
        "emulator_rt": rt_note,
    }
    if FLAGS.raw:
        out["raw"] = {"servo_period_ms": np.round(np.asarray(periods), 3).tolist(),
                      **{f"{k}_ms": np.round(np.asarray(v), 3).tolist() for k, v in res.servo_cycle_ms.items()}}
    if periods is not None and len(periods):
        out["servo_period_p99_within_1ms_of_nominal"] = bool(abs(np.percentile(periods, 99) - nominal) <= 1.0)
    return out


def main(argv):
    del argv
    real = None
    policy_desc = "scripted push_buttons oracle (sage_jax.runtime.testing.ButtonsOraclePolicy)"
    if FLAGS.checkpoint:
        from sage_jax.policy import Policy

        t0 = time.monotonic()
        real = Policy.load(FLAGS.checkpoint)
        policy_desc = (f"Policy.load({FLAGS.checkpoint!r}) ({real.spec.describe()}), loaded in "
                       f"{time.monotonic() - t0:.1f} s; actions from the scripted oracle")
    result = {"benchmark": "sage_jax runtime vs emulated UR controller (ur_rtde 1.6.5)",
              "date": time.strftime("%Y-%m-%d %H:%M:%S"), "machine": platform.platform(),
              "cpus": os.cpu_count(), "python": sys.version.split()[0], "policy": policy_desc,
              "pacing": FLAGS.pacing, "rt_priority": FLAGS.rt_priority, "seconds_per_rate": FLAGS.seconds,
              "inference_budget_s": FLAGS.inference_budget, "max_frame_age_s": FLAGS.max_frame_age,
              "rates": {}}
    for i, r in enumerate(FLAGS.rates):
        result["rates"][f"{int(r)}Hz"] = bench_rate(int(r), i, real)
        result["rates"][f"{int(r)}Hz"]["bare_loop_period_ms"] = machine_floor(int(r), min(FLAGS.seconds, 5.0))
        print(json.dumps({f"{int(r)}Hz": result["rates"][f"{int(r)}Hz"]}, indent=1), flush=True)
    r125 = result["rates"].get("125Hz", {})
    result["target"] = {"servo_period_p99_within_1ms_at_125Hz": r125.get("servo_period_p99_within_1ms_of_nominal")}
    with open(FLAGS.out, "w") as f:
        json.dump(result, f, indent=1)
    print(f"wrote {FLAGS.out}")


if __name__ == "__main__":
    app.run(main)
