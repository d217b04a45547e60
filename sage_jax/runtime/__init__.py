"""The robot runtime (DESIGN §7): a trained policy driving a UR5 through ur_rtde, or the simulated robot.

Entry point: ``python -m sage_jax.run_robot`` (flags in ``sage_jax/run_robot.py``), which calls
:func:`sage_jax.runtime.runner.run` with a :class:`~sage_jax.runtime.runner.RunConfig`.

Pieces, one job each::

    runner.py         run(RunConfig, policy=, backend=, camera=, env=, emulator=) -> RunResult (exit code, timings)
    policy_loop.py    PolicyLoop: newest frame + state -> policy.step every frame, chunk every n steps,
                      actions timestamped from the frame time, late ones dropped, tail replaced,
                      optional temporal ensembling; warm_up() before the arm moves
    servo_loop.py     ServoLoop: own thread, init_period/wait_period pacing, trajectory one period ahead,
                      safety checks, servo(); servoStop from this thread on any fault or finish
    servo_process.py  the ur5 servo loop in its own process (default for --robot ur5): UR5ProcessBackend
                      (this process: RTDE receive only) + ServoProcess handle; stop flag and watchdog
                      inputs on a shared page, faults and timings back as JSON lines
    interpolation.py  PoseTrajectory: linear position + slerp rotation between timestamped waypoints,
                      speed-capped replace_tail()
    safety.py         RuntimeFault(kind) -> exit code, SafetyLimits (box, speed caps; from flags, the
                      checkpoint's runtime.json 'safety' or config.robot), clamp_to_workspace, clamp_step
    supervisor.py     first-fault-wins stop state + the watchdogs run by the servo thread (camera frame
                      age, inference time)
    camera.py         Camera thread (newest frame + timestamp, age), to_policy_input (centre crop +
                      INTER_AREA resize to spec.cameras), OpenCVCamera, SimCamera
    gripper.py        Gripper protocol, DigitalOutputGripper (RTDEIOInterface DO), SimGripper
    recorder.py       EpisodeRecorder: --record DIR, per-tick files, finalised into the dataset,
                      recovered after a crash
    backends/base.py  RobotBackend protocol, RobotState, TaskStatus, MonotonicPacer
    backends/ur5.py   UR5Backend (the only ur_rtde importer; ur-rtde==1.6.5)
    backends/sim.py   SimBackend over a sage_jax.sim env (same interface)
    testing.py        scripted stand-ins for tests/benchmarks (push_buttons oracle policy, ProbePolicy,
                      StallableCamera)
    emulator/         emulated UR controller for tests (separate owner)

``--camera sim`` (tests and dry runs only): frames are rendered from the simulated scene the robot
lives in -- with ``--robot sim`` the backend's env, with ``--robot ur5 --emulate`` the env behind the
emulated controller's arm (``SimTaskArm``), so what the camera sees is what the commanded arm did.
MuJoCo's GL context is thread-bound, so the SimCamera thread does all rendering (see SimCamera).

Threads: main (waits; handles SIGINT/SIGTERM at once), policy-loop, camera, plus ur_rtde's own receive
threads; the servo loop is a thread of the servo process (ur5) or of this one (sim, --noservo_process),
optionally SCHED_FIFO via --rt_priority.
"""
