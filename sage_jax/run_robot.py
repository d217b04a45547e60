"""Run a trained policy on a UR5 through ur_rtde, or on the simulated robot.

    # real arm, wrist camera on /dev/video0, workspace box in the base frame (m)
    python -m sage_jax.run_robot --checkpoint DIR --robot ur5 --robot_ip 192.168.1.10 --camera 0 \\
        --workspace_low "-0.7 -0.4 0.02" --workspace_high "-0.2 0.4 0.4" --record runs/robot_data

    # the simulated robot (MuJoCo scene of the checkpoint's task), camera rendered from that scene
    python -m sage_jax.run_robot --checkpoint DIR --robot sim --camera sim --max_duration 60

    # a seed ensemble: three trainings of one recipe, each chunk the medoid of their three chunks
    python -m sage_jax.run_robot --checkpoint runs/s0,runs/s1,runs/s2 --ensemble_combine medoid --robot sim \\
        --camera sim

    # the ur5 path end to end without an arm: an emulated controller on a loopback address,
    # backed by the sim scene; --camera sim renders that scene (tests and dry runs only)
    python -m sage_jax.run_robot --checkpoint DIR --robot ur5 --robot_ip 127.0.0.2 --emulate --camera sim

Exit status: 0 on a clean finish (task done or --max_duration), 2 for a flag/config error, else
the fault's code (``sage_jax.runtime.safety.FAULT_EXIT_CODES``: 3 connection lost, 4 protective
stop, 5 emergency stop, 6 stale camera, 7 inference over budget, 8 non-finite target, 9 target
outside the workspace, 10 command refused, 11 control script stopped, 12 exception, 130 SIGINT,
143 SIGTERM).  On every exit path the arm gets servoStop, then stopScript and disconnect.
"""

from __future__ import annotations

import json
import os
import sys

from absl import app, flags

from sage_jax.models.precision import WEIGHTS_DTYPES
from sage_jax.policy_api import ENSEMBLE_COMBINE

FLAGS = flags.FLAGS
flags.DEFINE_string("checkpoint", None, "Checkpoint directory (sage_jax.train); its runtime.json may hold 'safety' "
                    "limits. A comma-separated list runs the trainings as one seed ensemble (their limits must agree; "
                    "a chunk costs one member's times their number).")
flags.DEFINE_enum("ensemble_combine", "mean_epsilon", list(ENSEMBLE_COMBINE),
                  "An ensemble's chunk: denoised with the members' mean ε, or each member's own, the one nearest the "
                  "others taken (sage_jax.policy_ensemble).")
flags.DEFINE_enum("robot", "ur5", ["ur5", "sim"], "Robot backend.")
flags.DEFINE_string("robot_ip", "127.0.0.1", "UR controller address (ur5).")
flags.DEFINE_string("camera", "0", "OpenCV device index or path, or 'sim' (render the simulated scene: --robot sim or "
                    "--emulate; tests and dry runs only).")
flags.DEFINE_float("frequency", 0.0, "Policy loop rate in Hz; 0 = the policy's training fps.")
flags.DEFINE_float("max_duration", 60.0, "Seconds per episode.")
flags.DEFINE_bool("dry_run", False, "Compute and log, never move the arm (ur5: no control interface is opened).")
flags.DEFINE_string("inject_states", "", "Stage ids to inject, one episode each, e.g. '0 1 2' (-1 = none).")
flags.DEFINE_string("record", None, "Record episodes (dataset format, predicted stages as labels) into this directory.")
flags.DEFINE_float("servo_frequency", 0.0, "servoL rate in Hz; 0 = the controller's (125 CB3 / 500 e-Series; sim 125).")
flags.DEFINE_float("lookahead", 0.1, "servoL lookahead_time in s, [0.03, 0.2].")
flags.DEFINE_float("gain", 300.0, "servoL gain, [100, 2000].")
flags.DEFINE_enum("pacing", "rtde", ["rtde", "monotonic"], "Servo pacing: ur_rtde initPeriod/waitPeriod or our own.")
flags.DEFINE_string("workspace_low", None, "Workspace box corner 'x y z' (m, base frame); overrides the checkpoint.")
flags.DEFINE_string("workspace_high", None, "Workspace box corner 'x y z' (m, base frame); overrides the checkpoint.")
flags.DEFINE_float("max_pos_speed", None, "TCP speed cap in m/s (default 0.25 or the checkpoint's).")
flags.DEFINE_float("max_rot_speed", None, "TCP rotation speed cap in rad/s (default 0.6 or the checkpoint's).")
flags.DEFINE_float("workspace_tolerance", None, "Targets this far (m) outside the box are clamped; further is a fault.")
flags.DEFINE_float("inference_budget", 0.0, "Max seconds per policy step; 0 = one control period.")
flags.DEFINE_float("max_frame_age", 0.0, "Max camera frame age in s; 0 = three control periods.")
flags.DEFINE_integer("steps_per_chunk", 0, "Sample a chunk every this many frames; 0 = n_action_steps.")
flags.DEFINE_float("temporal_ensemble", 0.0, "ACT-style ensembling coefficient for overlapping chunks; 0 = off.")
flags.DEFINE_float("watchdog_hz", 10.0, "ur5: control-script watchdog (setWatchdog) in Hz; the script stops if servo "
                   "packages stop for longer than 1/watchdog_hz s. 0 = off.")
flags.DEFINE_integer("rt_priority", 0, "SCHED_FIFO priority (1-99) for the servo thread; 0 = normal scheduling. "
                     "Needs root or CAP_SYS_NICE; failure to set it is logged, not fatal.")
flags.DEFINE_bool("servo_process", True, "ur5: run the servo loop in its own process (immune to this process's GIL "
                  "and load); --noservo_process runs it as a thread here.")
flags.DEFINE_integer("gripper_do", 0, "Digital output driving the gripper (high = closed).")
flags.DEFINE_bool("gripper_tool_do", False, "Use a tool digital output instead of a standard one.")
flags.DEFINE_string("sim_task", None, "Sim task (default: the checkpoint's task).")
flags.DEFINE_integer("sim_seed", 0, "Sim scene seed.")
flags.DEFINE_bool("emulate", False, "ur5: start an emulated UR controller at --robot_ip backed by the sim scene.")
flags.DEFINE_float("guidance_scale", None, "Classifier-free guidance w (default: the checkpoint's).")
flags.DEFINE_float("guidance_min_noise", None, "Guide only the denoising steps at timesteps >= this share of the "
                   "chain (0 = every step; default: the checkpoint's).")
flags.DEFINE_integer("inference_steps", None, "Denoising steps per chunk (default: the checkpoint's).")
flags.DEFINE_enum("weights_dtype", "float32", list(WEIGHTS_DTYPES),
                  "Noise predictor conv weights at inference (bfloat16, int8: faster action chunks on a "
                  "CPU; sage_jax.models.precision).")
flags.DEFINE_string("summary_json", None, "Write the run summary (exit code, message, timings) to this JSON file.")


def main(argv):
    del argv
    from sage_jax.runtime import safety
    from sage_jax.runtime.runner import RunConfig, run

    try:
        inject = tuple(int(s) for s in FLAGS.inject_states.replace(",", " ").split())
    except ValueError:
        print(f"EXIT 2 configuration error: --inject_states: expected stage ids like '0 1 2', got "
              f"{FLAGS.inject_states!r}", file=sys.stderr)
        return 2
    try:
        low = safety.parse_floats(FLAGS.workspace_low, 3, "workspace_low") if FLAGS.workspace_low else None
        high = safety.parse_floats(FLAGS.workspace_high, 3, "workspace_high") if FLAGS.workspace_high else None
    except ValueError as e:
        print(f"EXIT 2 configuration error: {e}", file=sys.stderr)
        return 2
    cfg = RunConfig(checkpoint=FLAGS.checkpoint, robot=FLAGS.robot, robot_ip=FLAGS.robot_ip, camera=FLAGS.camera,
                    frequency=FLAGS.frequency, max_duration=FLAGS.max_duration, dry_run=FLAGS.dry_run,
                    inject_states=inject, record=FLAGS.record, servo_frequency=FLAGS.servo_frequency,
                    lookahead=FLAGS.lookahead, gain=FLAGS.gain, pacing=FLAGS.pacing, workspace_low=low,
                    workspace_high=high, max_pos_speed=FLAGS.max_pos_speed, max_rot_speed=FLAGS.max_rot_speed,
                    workspace_tolerance=FLAGS.workspace_tolerance, inference_budget=FLAGS.inference_budget,
                    max_frame_age=FLAGS.max_frame_age, steps_per_chunk=FLAGS.steps_per_chunk,
                    temporal_ensemble=FLAGS.temporal_ensemble, gripper_do=FLAGS.gripper_do,
                    gripper_tool_do=FLAGS.gripper_tool_do, sim_task=FLAGS.sim_task, sim_seed=FLAGS.sim_seed,
                    emulate=FLAGS.emulate, watchdog_hz=FLAGS.watchdog_hz,
                    rt_priority=FLAGS.rt_priority, servo_process=FLAGS.servo_process,
                    guidance_scale=FLAGS.guidance_scale, inference_steps=FLAGS.inference_steps,
                    weights_dtype=FLAGS.weights_dtype, guidance_min_noise=FLAGS.guidance_min_noise,
                    ensemble_combine=FLAGS.ensemble_combine)
    result = run(cfg, log=lambda *a: print(*a, flush=True))
    if FLAGS.summary_json:
        with open(FLAGS.summary_json, "w") as f:
            json.dump(result.summary(), f, indent=1, default=str)
    if FLAGS.robot == "ur5":
        from sage_jax.runtime.backends import ur5

        if ur5.release_dead_interfaces():
            # an RTDEIOInterface on a dead connection would abort the process in its destructor
            # (ur_rtde 1.6.5), replacing our exit code by 134: leave without running destructors
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(result.exit_code)
    return result.exit_code


if __name__ == "__main__":
    flags.mark_flag_as_required("checkpoint")
    app.run(lambda argv: sys.exit(main(argv)))
