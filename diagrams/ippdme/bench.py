"""Performance of the I++ DME server (``benchmarks()``, for ``microcmm bench``).

* **Round trip of commands that need no motion** while the simulation runs: the server on the twin
  in real time (its simulator thread advancing all along), a client in *another process* (CMM
  software is one; a plain blocking socket, no reader thread) sends one line and waits for its ``%``.
  ``Get``, ``GetProp`` and ``GetErrStatusE`` with the machine at rest; the event commands
  ``GetErrStatusE`` and ``GetPropE`` also while a ``GoTo`` runs (command-tag commands run in order, so a
  ``Get`` sent during a GoTo is answered after it: the spec's rule; position while moving comes from
  ``OnMoveReportE``). Median and p99 [ms]; targets 1 ms and 5 ms.
* **Memory over a long session**: 1e4 such commands (2e3 when ``quick``) in two sessions of half each,
  after a warm-up; the server process's traced Python memory (tracemalloc: all of it, split into what
  the simulator thread allocated, which grows with simulated time whoever is connected, and the rest:
  the server, its threads, the clients' results) and its peak RSS (resource) before and after.
* **PtMeas time per point through the server** against the executor's own: the same 6 points on the
  sphere (kinematic plant, ideal components, as fast as possible, one machine) as PtMeas lines over TCP
  and as executor commands put straight on the machine's queue, in passes ordered executor, server,
  server, executor (load drift cancels), wall time per point, the ratio (target within 1.10).
"""
from __future__ import annotations

import json
import resource
import subprocess
import sys
import time
import tracemalloc

import numpy as np

# The client: another Python process with only the standard library (no pydrake to import).
_CLIENT = r"""
import json, socket, sys, time
host, port, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
lines, pre, nowait = (json.loads(a) for a in sys.argv[4:7])
s = socket.create_connection((host, port))
s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
f = s.makefile("rb")
def tr(line):
    s.sendall((line + "\r\n").encode())
    tag = line[:5].encode()
    while True:
        r = f.readline()
        if not r:
            raise SystemExit("closed")
        if r.startswith(tag + b" %"):
            return
for line in ["00001 StartSession()"] + pre:
    tr(line)
for line in nowait:
    s.sendall((line + "\r\n").encode())
sys.stdout.write("ready\n"); sys.stdout.flush()
sys.stdin.readline()
out = {}
for line in lines:
    ts = []
    for i in range(n):
        t0 = time.perf_counter(); tr(line); ts.append(time.perf_counter() - t0)
    out[line] = ts
tr("09999 EndSession()")
s.close()
sys.stdout.write(json.dumps(out) + "\n")
"""


def _client(address, n: int, lines, pre=(), nowait=(), go=None) -> dict:
    """Run the out-of-process client: a session, the ``pre`` transactions, the ``nowait`` lines sent,
    ``go()`` (if given), then n round trips of each line. Returns {line: [seconds, ...]}."""
    p = subprocess.Popen([sys.executable, "-c", _CLIENT, address[0], str(address[1]), str(n), json.dumps(list(lines)),
                          json.dumps(list(pre)), json.dumps(list(nowait))],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        if p.stdout.readline().strip() != "ready":
            raise RuntimeError("the benchmark client did not get a session")
        if go is not None:
            go()
        p.stdin.write("go\n")
        p.stdin.flush()
        res = json.loads(p.stdout.readline())
        p.wait(120)
        return res
    finally:
        if p.poll() is None:
            p.kill()


def _stats(ts) -> dict:
    a = np.asarray(ts, float) * 1e3
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}


def _cpu_s() -> float:
    """User + system CPU time of this process, all threads [s]."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


def round_trip_benchmarks(quick: bool = False) -> dict:
    from diagrams.ippdme.replay import Client, open_session
    from diagrams.ippdme.server import DmeServer
    from diagrams.live_machine import SimMachine
    from diagrams.scenario import load_scenario

    n = 300 if quick else 1000
    n_mem = 2000 if quick else 10000
    sc = load_scenario(None, overrides=["components.ideal=true", "plant=kinematic"])
    m = SimMachine(sc, plant="kinematic", realtime=True).start()
    srv = DmeServer(m, host="127.0.0.1", port=0).start()
    out = {}
    try:
        addr = srv.address[:2]
        at_rest = ["00010 Get(X(), Y(), Z())", "00011 GetProp(Tool.PtMeasPar.Speed())", "E0012 GetErrStatusE()"]
        t_sim0 = m.snapshot().t
        res = _client(addr, n, at_rest)
        for line, ts in res.items():
            out[f"at_rest_{line[6:].split('(')[0]}"] = _stats(ts)
        out["sim_time_advanced_s"] = m.snapshot().t - t_sim0

        # During a GoTo: the client starts one (not waiting for it), then sends event commands.
        moving = ["E0020 GetErrStatusE()", "E0021 GetPropE(Tool.PtMeasPar.Speed())"]
        modes = []
        res = _client(addr, min(n, 500), moving, pre=["00002 Home()", "00003 GoTo(X(-25), Y(0), Z(15))"],
                      nowait=["00004 GoTo(X(25), Y(0), Z(15))"],
                      go=lambda: (time.sleep(0.5), modes.append(m.snapshot().mode)))
        for line, ts in res.items():
            out[f"moving_{line[6:].split('(')[0]}"] = _stats(ts)
        out["moving_mode_at_start"] = modes[0] if modes else "?"

        # Memory over a long session: a warm-up session, then n_mem commands; tracemalloc snapshots
        # before and after (all of the process, and the server's own files), the peak RSS.
        mem_lines = ["E0030 GetErrStatusE()", "00031 Get(X(), Y(), Z())"]
        # allocations on the simulator thread (a frame of SimMachine._run in their traceback): the simulation's own
        sim_thread = [tracemalloc.Filter(True, "*/diagrams/live_machine.py", all_frames=True)]
        not_sim = [tracemalloc.Filter(False, "*/diagrams/live_machine.py", all_frames=True)]

        def growth(a, b, filters=None):
            if filters:
                a, b = a.filter_traces(filters), b.filter_traces(filters)
            return sum(st.size_diff for st in b.compare_to(a, "filename")) / 1024

        tracemalloc.start(40)
        _client(addr, 200, mem_lines)  # warm-up (caches, first allocations)
        time.sleep(0.3)
        n_each = n_mem // 4  # per line and session
        all_ts = np.zeros(4 * n_each)  # the round trips, kept in a buffer allocated before the first snapshot
        time.sleep(0.3)
        snaps, rss, t_mem0 = [tracemalloc.take_snapshot()], [_rss_mb()], m.snapshot().t
        for half in range(2):  # two sessions of n_mem / 2 commands each
            res = _client(addr, n_each, mem_lines)
            for k, ts in enumerate(res.values()):
                all_ts[(2 * half + k) * n_each:(2 * half + k + 1) * n_each] = ts
            del res, ts
            time.sleep(0.3)
            snaps.append(tracemalloc.take_snapshot())
            rss.append(_rss_mb())
        tracemalloc.stop()
        out["memory_commands"] = n_mem
        out["memory_traced_before_kb"] = sum(st.size for st in snaps[0].statistics("filename")) / 1024
        out["memory_traced_after_kb"] = sum(st.size for st in snaps[2].statistics("filename")) / 1024
        out["memory_traced_growth_first_half_kb"] = growth(snaps[0], snaps[1])
        out["memory_traced_growth_second_half_kb"] = growth(snaps[1], snaps[2])
        out["memory_traced_growth_server_kb"] = growth(snaps[0], snaps[2], not_sim)  # all but the simulator thread
        out["memory_traced_growth_simulation_kb"] = growth(snaps[0], snaps[2], sim_thread)
        out["memory_rss_peak_before_mb"] = rss[0]
        out["memory_rss_peak_after_mb"] = rss[2]
        out["memory_sim_time_advanced_s"] = m.snapshot().t - t_mem0
        out["memory_session_round_trip"] = _stats(all_ts)
    finally:
        srv.stop()
        m.stop()
    return out


def ptmeas_benchmarks(quick: bool = False) -> dict:
    """Wall time per PtMeas through the server against the same points put on the executor directly.

    One machine (kinematic plant, ideal components, as fast as possible) with the server on it; passes
    over the same points in the order executor, server, server, executor (ABBA: a drift of the machine's
    load between passes cancels to first order), each pass from the Home pose (untimed), after an untimed
    warm-up point each way. Returns the
    wall and simulated time per point of each way (sums over its passes) and their ratios."""
    from diagrams.ippdme.replay import measure_points, open_session
    from diagrams.ippdme.server import DmeServer
    from diagrams.live_machine import SimMachine
    from diagrams.program import load_program, plan_features
    from diagrams.program_run import scenario_with_part
    from diagrams.scenario import load_scenario
    from systems import commands as C

    n_pts = 3 if quick else 6
    order = ("executor", "server") if quick else ("executor", "server", "server", "executor")
    program = load_program("sphere")
    sc = scenario_with_part(load_scenario(None, overrides=["components.ideal=true", "plant=kinematic"]), program)
    out = {"points": n_pts, "passes": len(order)}
    wall = {"executor": 0.0, "server": 0.0}
    sim = {"executor": 0.0, "server": 0.0}
    cpu = {"executor": 0.0, "server": 0.0}  # this process's CPU time (all threads): robust to other jobs' load
    passes = []
    m = SimMachine(sc, plant="kinematic", realtime=False).start()
    try:
        rb = float(m.machine.probe.stylus_ball_radius)
        plan = plan_features(program, rb)[0]
        idx = np.linspace(0, len(plan.surface) - 1, n_pts).round().astype(int)
        surface, normals = plan.surface[idx], plan.normals[idx]
        centre = np.asarray(m.machine.envelope_centre, float)
        srv = DmeServer(m, host="127.0.0.1", port=0).start()
        try:
            cl, _ = open_session(srv.address[:2], "00001 StartSession()")
            try:
                measure_points(cl, np.zeros((0, 3)), np.zeros((0, 3)), first_tag=10)  # tool, report, Home
                # warm-up (untimed): the first PtMeas of a fresh machine is slow (caches, first plans:
                # a first timed pass measured 3.4 s per point against 2.0-2.2 s for the later ones)
                for way in ("executor", "server"):
                    m.wait(m.put(C.Home()).id, 600)
                    if way == "executor":
                        m.wait(m.put(C.PtMeas(nominal=tuple(surface[0] + rb * normals[0]),
                                              direction=tuple(-normals[0]))).id, 600)
                    else:
                        measure_points(cl, (surface[:1] - centre) * 1e3, normals[:1], first_tag=50, home=False)
                for k, way in enumerate(order):
                    ev = m.wait(m.put(C.Home()).id, 600)  # the same start pose for every pass (untimed)
                    if ev is None or ev.status != C.DONE:
                        raise RuntimeError(f"Home failed: {ev}")
                    t_sim0, t0, c0 = m.snapshot().t, time.perf_counter(), _cpu_s()
                    if way == "executor":
                        for p, nrm in zip(surface, normals):
                            ev = m.wait(m.put(C.PtMeas(nominal=tuple(p + rb * nrm), direction=tuple(-nrm))).id, 600)
                            if ev is None or ev.status != C.DONE:
                                raise RuntimeError(f"PtMeas failed: {ev}")
                    else:
                        measure_points(cl, (surface - centre) * 1e3, normals, first_tag=100 + 50 * k, home=False)
                    dw, ds, dc = time.perf_counter() - t0, m.snapshot().t - t_sim0, _cpu_s() - c0
                    wall[way] += dw
                    sim[way] += ds
                    cpu[way] += dc
                    passes.append(f"{way}:{dw / n_pts:.3f}/{dc / n_pts:.3f}")
            finally:
                cl.close()
        finally:
            srv.stop()
    finally:
        m.stop()
    n_way = len(order) // 2 * n_pts
    for way in ("executor", "server"):
        out[f"{way}_wall_per_point_s"] = wall[way] / n_way
        out[f"{way}_sim_per_point_s"] = sim[way] / n_way
        out[f"{way}_cpu_per_point_s"] = cpu[way] / n_way
    out["wall_cpu_per_point_by_pass_s"] = " ".join(passes)
    out["server_vs_executor_cpu"] = out["server_cpu_per_point_s"] / out["executor_cpu_per_point_s"]
    out["server_vs_executor_wall"] = out["server_wall_per_point_s"] / out["executor_wall_per_point_s"]
    out["server_vs_executor_sim"] = out["server_sim_per_point_s"] / out["executor_sim_per_point_s"]
    return out


def benchmarks(quick: bool = False) -> dict:
    """The I++ DME server's figures (see the module docstring), flat for ``microcmm bench``."""
    out = {}
    for k, v in round_trip_benchmarks(quick).items():
        if isinstance(v, dict):
            for kk, vv in v.items():
                out[f"{k}_{kk}"] = vv
        else:
            out[k] = v
    out.update({f"ptmeas_{k}": v for k, v in ptmeas_benchmarks(quick).items()})
    out["target_round_trip_median_ms"] = 1.0
    out["target_round_trip_p99_ms"] = 5.0
    out["target_ptmeas_ratio"] = 1.10
    return out


if __name__ == "__main__":
    quick = "--quick" in sys.argv
    print(json.dumps(benchmarks(quick), indent=2))
