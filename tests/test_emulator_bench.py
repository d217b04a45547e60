"""Emulator cost: CPU of the emulator process while ur_rtde streams servoL at 125 Hz (CB3) and
500 Hz (e-Series), and the client's servoL call time. Opt-in (it measures, it does not gate):

    SAGE_EMULATOR_BENCH=bench_emulator.json /work/venv/bin/pytest -q -s tests/test_emulator_bench.py
"""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest

OUT = os.environ.get("SAGE_EMULATOR_BENCH")
pytestmark = pytest.mark.skipif(not OUT, reason="set SAGE_EMULATOR_BENCH=<out.json> to run the emulator benchmark")

SECONDS = 4.0


def _measure(host: str, version: str, kinematics: str = "auto", seconds: float = SECONDS) -> dict:
    import rtde_control
    import rtde_receive

    from sage_jax.runtime.emulator import EmulatedController

    with EmulatedController(host, version=version, kinematics=kinematics) as emu:
        r = rtde_receive.RTDEReceiveInterface(host)
        c = rtde_control.RTDEControlInterface(host)
        time.sleep(0.5)
        cpu0, t0 = emu.cpu_seconds(), time.monotonic()
        time.sleep(1.0)
        idle = (emu.cpu_seconds() - cpu0) / (time.monotonic() - t0)
        target = np.array(r.getActualTCPPose())
        n = int(seconds * emu.frequency)
        calls, periods = [], []
        cpu0, t0 = emu.cpu_seconds(), time.monotonic()
        last = None
        for i in range(n):
            t_cycle = c.initPeriod()
            now = time.perf_counter()
            if last is not None:
                periods.append(now - last)
            last = now
            target[0] += 0.00005 * (1 if (i // 500) % 2 == 0 else -1)
            a = time.perf_counter()
            assert c.servoL(target.tolist(), 0.5, 0.5, emu.period, 0.1, 300)
            calls.append(time.perf_counter() - a)
            c.waitPeriod(t_cycle)
        wall = time.monotonic() - t0
        busy = (emu.cpu_seconds() - cpu0) / wall
        c.servoStop()
        overruns = emu.state()["overruns"]
        c.stopScript()
        c.disconnect()
        r.disconnect()
    us = lambda x, q: round(float(np.percentile(x, q)) * 1e6, 1)  # noqa: E731
    return {
        "version": version, "kinematics": kinematics, "frequency_hz": emu.frequency, "servoL_calls": n, "wall_s": round(wall, 3),
        "emulator_cpu_idle_pct": round(100 * idle, 1), "emulator_cpu_streaming_pct": round(100 * busy, 1),
        "servoL_call_us_p50": us(calls, 50), "servoL_call_us_p99": us(calls, 99), "servoL_call_us_max": us(calls, 100),
        "client_period_ms_p50": round(float(np.percentile(periods, 50)) * 1e3, 3),
        "client_period_ms_p99": round(float(np.percentile(periods, 99)) * 1e3, 3),
        "emulator_tick_overruns": overruns,
    }


def test_emulator_cpu_and_servoL_call_time():
    results = [_measure("127.58.0.21", "3.15"), _measure("127.58.0.22", "5.11"),
               _measure("127.58.0.23", "3.15", "builtin"), _measure("127.58.0.24", "5.11", "builtin")]
    for res in results:
        print(json.dumps(res))
    with open(OUT, "w") as f:
        json.dump({"machine_cpus": os.cpu_count(), "load_average": os.getloadavg(), "results": results}, f, indent=1)
