"""Tables of run summaries (Markdown)."""

from __future__ import annotations


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "-"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def demo_table(summaries: dict[tuple[str, str], dict]) -> str:
    """One row per city and agent set-up: the closed-loop score (NR-CLS for log agents, R-CLS for IDM agents, 0-100),
    validity counts and realism (ADE/FDE of simulated agents, metres)."""
    head = ("| city | agents | params | n | CLS | ADE m | FDE m | collisions | teleports | insertion fail. | "
            "emerg. brakes | unmatched | max place. err m | sim ms/step |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    cities = sorted({c for s in summaries.values() for c in s["cities"]})
    for city in [*cities, "overall"]:
        for (agents, params), summary in summaries.items():
            b = summary["overall"] if city == "overall" else summary["cities"].get(city)
            if b is None:
                continue
            lines.append(f"| {city} | {agents} | {params} | {b['n']} | {_fmt(b['cls'], 2)} | {_fmt(b['ade_m'])} | "
                         f"{_fmt(b['fde_m'])} | "
                         f"{b['collisions']} | {b['teleports']} | {b['insertion_failures']} | "
                         f"{b['emergency_brakes']} | {b['unmatched_agents']} | {_fmt(b['max_placement_error_m'], 4)} |"
                         f" {_fmt(b['sim_ms_per_step'])} |")
    lines.append("\nCLS: nuPlan's closed-loop score of the log-replay ego, NR-CLS with log agents and R-CLS with IDM "
                 "agents (x100).")
    return "\n".join(lines)


def planner_table(summaries: dict[tuple[str, str], dict]) -> str:
    """NR-CLS and R-CLS (x100) per city and planner; keys are (planner, agents) with agents log or idm."""
    planners = list(dict.fromkeys(planner for planner, _ in summaries))
    cities = sorted({c for s in summaries.values() for c in s["cities"]})
    head = "| city | n | " + " | ".join(f"{p} NR-CLS | {p} R-CLS" for p in planners) + " |"
    lines = [head, "|" + "---|" * (2 + 2 * len(planners))]
    for city in [*cities, "overall"]:
        cells = []
        n = None
        for planner in planners:
            for agents in ("log", "idm"):
                summary = summaries.get((planner, agents))
                block = None if summary is None else (summary["overall"] if city == "overall"
                                                      else summary["cities"].get(city))
                n = n or (block or {}).get("n")
                cells.append(_fmt(None if block is None else block["cls"], 2))
        lines.append(f"| {city} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
