"""The Markdown report and the machine description of ``benchmarks/speed.py``."""

from __future__ import annotations

import os
import platform
import subprocess
from typing import Any

import speed_profile
from speed_common import TARGETS, _version

import formation_env


# ---------------------------------------------------------------------- reporting
def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _memory_gb() -> float | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable"):
                    return int(line.split()[1]) / 2**20
    except OSError:
        pass
    return None


def load() -> dict[str, Any]:
    """The machine's load averages now (1, 5, 15 min) and ``uptime``'s line."""
    try:
        averages = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        averages = None
    try:
        line = subprocess.run(
            ["uptime"], capture_output=True, text=True, timeout=5
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        line = ""
    return {"loadavg": averages, "uptime": line}


PEERS = ("mpe2", "vmas", "navground", "torch", "numba", "numpy", "pettingzoo")


def machine_info() -> dict[str, Any]:
    """CPU model, cores, memory, Python and the versions of the peers."""
    import numba

    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "memory_available_gb": _memory_gb(),
        "os": platform.platform(),
        "python": platform.python_version(),
        "formation_env": formation_env.__version__,
        "numba_threads": numba.config.NUMBA_NUM_THREADS,
        **{name: _version(name) for name in PEERS},
    }


def _fmt(rate: float | None) -> str:
    if rate is None:
        return "-"
    if rate >= 1e6:
        return f"{rate / 1e6:.2f} M"
    if rate >= 1e4:
        return f"{rate / 1e3:.0f} k"
    if rate >= 1e3:
        return f"{rate / 1e3:.1f} k"
    return f"{rate:.0f}"


def _ratio(a: float | None, b: float | None) -> str:
    return "-" if not a or not b else f"{a / b:.2g}x" if a / b < 10 else f"{a / b:.0f}x"


def _verdict(a: float | None, b: float | None, target: float | None) -> str:
    if target is None:
        return ""
    if not a or not b:
        return f">= {target:g}x: not measured"
    return f">= {target:g}x: {'met' if a / b >= target else 'missed'}"


def _md_header(result: dict[str, Any]) -> list[str]:
    m, s = result["machine"], result["settings"]
    peers = ", ".join(f"{k} {m[k]}" for k in PEERS if m.get(k))
    before, after = s["load_before"], s["load_after"]
    return [
        f"Command: `{s['command']}`",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores, {m['os']}; Python {m['python']}, "
        f"formation_env {m['formation_env']}, {peers}.",
        f"Load averages (1, 5, 15 min): {before['loadavg']} before, "
        f"{after['loadavg']} after. One thread per side, {s['rounds']} interleaved "
        f"rounds of {s['seconds']:g} s, best round; {s['wall_s']:.0f} s in all.",
    ]


def _md_parallel(rows: list[dict[str, Any]], module: str | None) -> list[str]:
    out = [
        "",
        f"(a) ParallelEnv (PettingZoo dict API, random actions) vs MPE2 "
        f"`{module or 'simple_spread'}`, steps/s:",
        "",
        "| N | formation_env | MPE2 | ratio | target |",
        "|---:|---:|---:|---:|:---|",
    ]
    for r in rows:
        ours, peer = r["formation_env"], r["mpe2"]
        goal = _verdict(ours, peer, TARGETS["parallel"].get(r["n_agents"]))
        out.append(
            f"| {r['n_agents']} | {_fmt(ours)} | {_fmt(peer)} | "
            f"{_ratio(ours, peer)} | {goal} |"
        )
    return out


def _md_vector(rows: list[dict[str, Any]], collide: bool) -> list[str]:
    state = "on" if collide else "off"
    out = [
        "",
        f"(b) `vector_env` vs VMAS CPU (DiffDrive agents, collisions {state}), "
        "agent-steps/s (B x N x steps/s):",
        "",
        "| N | B | formation_env | VMAS | ratio | target |",
        "|---:|---:|---:|---:|---:|:---|",
    ]
    for r in rows:
        ours, peer = r["formation_env"], r["vmas"]
        target = TARGETS["vector"].get((r["num_envs"], r["n_agents"]))
        goal = r.get("note") or _verdict(ours, peer, target)
        out.append(
            f"| {r['n_agents']} | {r['num_envs']} | {_fmt(ours)} | {_fmt(peer)} | "
            f"{_ratio(ours, peer)} | {goal} |"
        )
    return out


def _md_breakdown(rows: list[dict[str, Any]]) -> list[str]:
    rows = [r for r in rows if r.get("breakdown")]
    if not rows:
        return []
    names = speed_profile.PARTS
    out = [
        "",
        "(b) where a `vector_env` step's time goes, µs per step (compiled kernels as "
        "profiled, infos and Python the rest of the plain step time):",
        "",
        "| N | B | step | " + " | ".join(names) + " | kernels' share |",
        "|---:|---:|---:|" + "---:|" * len(names) + "---:|",
    ]
    for r in rows:
        part = r["breakdown"]
        compiled = part["dynamics"] + part["finite"] + part["task"]
        share = compiled / part["step_us"] if part["step_us"] > 0 else 0.0
        cells = " | ".join(f"{part[k]:.1f}" for k in names)
        out.append(
            f"| {r['n_agents']} | {r['num_envs']} | {part['step_us']:.1f} | {cells} "
            f"| {share:.0%} |"
        )
    return out


def _md_threads(rows: list[dict[str, Any]]) -> list[str]:
    if not rows:
        return []
    k = rows[0]["threads"]
    out = [
        "",
        f"(c) `vector_env(B, num_threads={k})` vs `num_threads=1`, agent-steps/s:",
        "",
        f"| N | B | 1 thread | {k} threads | speed-up | target |",
        "|---:|---:|---:|---:|---:|:---|",
    ]
    for r in rows:
        one, many = r["threads_1"], r[f"threads_{k}"]
        out.append(
            f"| {r['n_agents']} | {r['num_envs']} | {_fmt(one)} | {_fmt(many)} | "
            f"{_ratio(many, one)} | {_verdict(many, one, TARGETS['threads'])} |"
        )
    wakes = [r["wake"] for r in rows if r.get("wake")]
    if wakes:
        gaps = list(wakes[0]["parallel_ms"])
        out += [
            "",
            f"The task kernel alone, ms (median of 40 calls): one thread, and {k} "
            f"threads after a gap of busy Python, as a step leaves between its "
            f"`prange` launches (`speed_profile.wake_cost`):",
            "",
            "| N | B | 1 thread | " + " | ".join(f"{k} threads, gap {g:g} ms" for g in gaps) + " |",
            "|---:|---:|---:|" + "---:|" * len(gaps),
        ]
        for w in wakes:
            cells = " | ".join(f"{w['parallel_ms'][g]:.2f}" for g in gaps)
            out.append(
                f"| {w['n_agents']} | {w['num_envs']} | {w['serial_ms']:.2f} | {cells} |"
            )
    return out


def _md_loop(rows: list[dict[str, Any]]) -> list[str]:
    if not rows:
        return []
    out = [
        "",
        "(d) The benchmark loop (`vector_field` + env through `rollout`, one "
        "process) and `formation-bench` itself (`--controllers vector_field "
        "--episodes 32 --workers 1`: `steps_per_s x N` of its `summary.json`) vs "
        "navground `world.run` (2WDiff agents, ORCA), agent-steps/s:",
        "",
        "| scenario | N | loop (best B) | formation-bench | navground, ORCA every "
        "step | loop ratio | bench ratio | target | navground, ORCA at 10 Hz | "
        "bench ratio |",
        "|:---|---:|---:|---:|---:|---:|---:|:---|---:|---:|",
    ]
    def verdict(a: float | None, b: float | None) -> str:
        return _verdict(a, b, TARGETS["bench"])  # the target: N = 3 and 10

    for r in rows:
        ours, bench = r["loop"], r.get("bench")
        peer, slow = r["navground"], r["navground_10hz"]
        out.append(
            f"| {r['scenario']} | {r['n_agents']} | {_fmt(ours)} (B = "
            f"{r['best_batch']}) | {_fmt(bench)} | {_fmt(peer)} | "
            f"{_ratio(ours, peer)} | {_ratio(bench, peer)} | "
            f"{verdict(bench, peer) if r['n_agents'] in (3, 10) else ''} | "
            f"{_fmt(slow)} | "
            f"{_ratio(bench, slow)} |"
        )
    batches = list(rows[0]["by_batch"])
    out += [
        "",
        "The loop by batch size B (episodes stepped together), agent-steps/s:",
        "",
        "| scenario | " + " | ".join(f"B = {b}" for b in batches) + " |",
        "|:---|" + "---:|" * len(batches),
    ]
    for r in rows:
        cells = [_fmt(r["by_batch"][b]) for b in batches]
        out.append(f"| {r['scenario']} | " + " | ".join(cells) + " |")
    return out


def _md_train(train: dict[str, Any] | None) -> list[str]:
    if not train:
        return []
    return [
        "",
        f"(e) `formation-train` ({train['scenario']} {train['algo']}, "
        f"{train['num_teams']} teams of {train['n_agents']}, "
        f"{train['timesteps']} robot-steps): "
        f"{_fmt(train['robot_steps_per_s'])} robot-steps/s (SB3's samples/s), "
        f"{_fmt(train['team_steps_per_s'])} team env-steps/s over "
        f"{train['learn_s']:.1f} s of learning; the env's share "
        f"{train['env_share']:.0%}.",
    ]


def _md_compile(comp: dict[str, Any] | None) -> list[str]:
    if not comp:
        return []
    out = [
        "",
        "(f) numba compile: `import formation_env`, `vector_env(4).reset()`, one "
        "`step()`, in a fresh process, with an empty and with a filled "
        f"`NUMBA_CACHE_DIR` ({comp['cache_kb']:.0f} kB filled), seconds:",
        "",
        "| start | import | reset | step | together | whole process |",
        "|:---|---:|---:|---:|---:|---:|",
    ]
    for key, label in (("cold", "cold (empty cache)"), ("warm", "warm (cache)")):
        c = comp[key]
        out.append(
            f"| {label} | {c['import_s']:.2f} | {c['reset_s']:.2f} | "
            f"{c['step_s']:.2f} | {c['total_s']:.2f} | {c['process_s']:.2f} |"
        )
    return out


def _md_controllers(cost: dict[str, Any] | None) -> list[str]:
    if not cost:
        return []
    beside = "one other busy process beside it" if cost["busy"] else "no other load"
    out = [
        "",
        f"(g) Controllers in default settings (no thread variables, {beside}): "
        f"`act_batch` + `step` of `vector_env({cost['num_envs']}, "
        f'scenario="{cost["scenario"]}")`, batch-steps/s, best of '
        f"{cost['rounds']} interleaved rounds:",
        "",
        "| controller | batch-steps/s | cost vs first | target |",
        "|:---|---:|---:|:---|",
    ]
    limit = TARGETS["controllers"]
    for r in cost["rows"]:
        c = r["cost"]
        verdict = (
            "-" if c is None else f"<= {limit:g}x: {'met' if c <= limit else 'missed'}"
        )
        ratio = "-" if c is None else f"{c:.2f}x"
        note = f" ({r['note']})" if r["note"] else ""
        out.append(
            f"| {r['controller']}{note} | {_fmt(r['batch_steps_per_s'])} | {ratio} | "
            f"{verdict} |"
        )
    return out


def markdown(result: dict[str, Any]) -> str:
    """The run as Markdown: command and machine, then one table per section."""
    s = result["settings"]
    out = _md_header(result)
    if result.get("parallel"):
        out += _md_parallel(result["parallel"], s.get("mpe_module"))
    if result.get("vector"):
        out += _md_vector(result["vector"], s["vmas_collide"])
        out += _md_breakdown(result["vector"])
    out += _md_threads(result.get("threads", []))
    out += _md_loop(result.get("loop", []))
    out += _md_train(result.get("train"))
    out += _md_compile(result.get("compile"))
    out += _md_controllers(result.get("controllers"))
    return "\n".join(out)
