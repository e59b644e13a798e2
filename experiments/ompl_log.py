"""OMPL benchmark logs (ompl.tools.Benchmark.saveResultsToFile) read, and written into the SQLite
database Planner Arena reads (the schema of OMPL's ompl_benchmark_statistics.py, which the
1.7.0 wheel does not ship)."""
from __future__ import annotations

import math
import sqlite3
from pathlib import Path

from armfilter.errors import ArmfilterError

SCHEMA = [
    "CREATE TABLE IF NOT EXISTS experiments (id INTEGER PRIMARY KEY AUTOINCREMENT, name VARCHAR(512), totaltime REAL,"
    " timelimit REAL, memorylimit REAL, runcount INTEGER, version VARCHAR(128), hostname VARCHAR(1024), cpuinfo TEXT,"
    " date DATETIME, seed INTEGER, setup TEXT)",
    "CREATE TABLE IF NOT EXISTS plannerConfigs (id INTEGER PRIMARY KEY AUTOINCREMENT, name VARCHAR(512) NOT NULL,"
    " settings TEXT)",
    "CREATE TABLE IF NOT EXISTS enums (name VARCHAR(512), value INTEGER, description TEXT, PRIMARY KEY (name, value))",
    "CREATE TABLE IF NOT EXISTS runs (id INTEGER PRIMARY KEY AUTOINCREMENT, experimentid INTEGER, plannerid INTEGER,"
    " FOREIGN KEY (experimentid) REFERENCES experiments(id) ON DELETE CASCADE,"
    " FOREIGN KEY (plannerid) REFERENCES plannerConfigs(id) ON DELETE CASCADE)",
    "CREATE TABLE IF NOT EXISTS progress (runid INTEGER, time REAL, PRIMARY KEY (runid, time),"
    " FOREIGN KEY (runid) REFERENCES runs(id) ON DELETE CASCADE)",
]


def create_views(con) -> None:
    """The two views OMPL's ompl_benchmark_statistics.py adds and Planner Arena reads, computed
    as that script computes them: bestPlannerConfigsPerExperiment (plannerid, experimentid,
    avg_solved, avg_total_time) and bestPlannerConfigs (plannerid, avg_solved, avg_total_time),
    one row per planner name (and experiment): one of its configurations, picked by SQLite's
    MIN(avg_solved) as in OMPL's query, with that configuration's mean success and mean time,
    rows ordered by success (descending), then time. A run's time includes its simplification
    time when the runs record one."""
    columns = {r[1] for r in con.execute("PRAGMA table_info(runs)")}
    total = "runs.time + runs.simplification_time" if "simplification_time" in columns else "runs.time"
    per_run = (f"SELECT runs.plannerid AS plannerid, plannerConfigs.name AS plannerName, runs.experimentid AS "
               f"experimentid, runs.solved AS solved, {total} AS total_time FROM runs "
               f"JOIN plannerConfigs ON plannerConfigs.id = runs.plannerid")
    for view, keys in (("bestPlannerConfigsPerExperiment", ["experimentid"]), ("bestPlannerConfigs", [])):
        group = ", ".join(["plannerid"] + keys)
        per_config = (f"SELECT plannerid, plannerName, {''.join(k + ', ' for k in keys)}AVG(solved) AS avg_solved, "
                      f"AVG(total_time) AS avg_total_time FROM ({per_run}) GROUP BY {group}")
        best = (f"SELECT plannerid, {''.join(k + ', ' for k in keys)}MIN(avg_solved) AS avg_solved, avg_total_time "
                f"FROM ({per_config}) GROUP BY {', '.join(['plannerName'] + keys)} "
                f"ORDER BY avg_solved DESC, avg_total_time ASC")
        con.execute(f"DROP VIEW IF EXISTS {view}")
        con.execute(f"CREATE VIEW {view} AS {best}")


class LogFormatError(ArmfilterError):
    """An OMPL benchmark log that does not have the expected layout; names file and line."""


class _Lines:
    def __init__(self, path: Path):
        self.path, self.lines, self.i = path, path.read_text().splitlines(), 0

    def next(self) -> str:
        if self.i >= len(self.lines):
            raise LogFormatError(f"{self.path}: ends early (line {self.i + 1})")
        self.i += 1
        return self.lines[self.i - 1]

    def count(self, what: str) -> int:
        line = self.next()
        try:
            return int(line.split()[0])
        except (ValueError, IndexError):
            raise LogFormatError(f"{self.path}:{self.i}: expected the number of {what}, got {line!r}") from None

    def block(self) -> str:
        if self.next().strip() != "<<<|":
            raise LogFormatError(f"{self.path}:{self.i}: expected '<<<|'")
        out = []
        while (line := self.next()).strip() != "|>>>":
            out.append(line)
        return "\n".join(out)


def _value(text: str, kind: str):
    text = text.strip()
    if text in ("", "nan", "inf", "-inf"):
        return None if text in ("", "nan") else float(text)
    if kind in ("BOOLEAN", "INTEGER", "ENUM"):
        return int(float(text))
    return float(text)


def read_log(path: str | Path) -> dict:
    """An OMPL benchmark log as a dict: experiment fields, enums and planners with their runs."""
    lines = _Lines(Path(path))
    version = lines.next().replace("OMPL version", "").strip()
    name = lines.next().replace("Experiment", "", 1).strip()
    for _ in range(lines.count("experiment properties")):
        lines.next()
    hostname = lines.next().replace("Running on", "").strip()
    date = lines.next().replace("Starting at", "").strip()
    setup, cpuinfo = lines.block(), lines.block()
    exp = {"name": name, "version": version, "hostname": hostname, "date": date, "setup": setup, "cpuinfo": cpuinfo,
           "seed": lines.count("seed"), "timelimit": float(lines.next().split()[0]),
           "memorylimit": float(lines.next().split()[0])}
    runcount_line = lines.next()
    exp["runcount"] = None if runcount_line.startswith("-") else int(runcount_line.split()[0])
    exp["totaltime"] = float(lines.next().split()[0])
    exp["enums"] = {}
    for _ in range(lines.count("enum types")):
        fields = lines.next().split("|")
        exp["enums"][fields[0]] = fields[1:]
    exp["planners"] = []
    for _ in range(lines.count("planners")):
        planner = {"name": lines.next().strip(), "settings": []}
        planner["settings"] = [lines.next().strip() for _ in range(lines.count("common properties"))]
        props = [lines.next().strip().rsplit(" ", 1) for _ in range(lines.count("run properties"))]
        planner["properties"] = [(n, k) for n, k in props]
        runs = []
        for _ in range(lines.count("runs")):
            cells = [c for c in lines.next().split(";")][: len(props)]
            runs.append({n: _value(c, k) for (n, k), c in zip(props, cells)})
        planner["runs"] = runs
        planner["progress"], planner["progress_properties"] = [], []
        line = lines.next()
        if line.strip() != ".":
            n_progress = int(line.split()[0])
            planner["progress_properties"] = [lines.next().strip().rsplit(" ", 1) for _ in range(n_progress)]
            for _ in range(lines.count("progress runs")):
                samples = [s for s in lines.next().split(";") if s.strip()]
                planner["progress"].append([
                    {n: _value(v, k) for (n, k), v in zip(planner["progress_properties"], s.split(","))}
                    for s in samples])
            if lines.next().strip() != ".":
                raise LogFormatError(f"{lines.path}:{lines.i}: expected '.' after {planner['name']}")
        exp["planners"].append(planner)
    return exp


def _column(name: str) -> str:
    return '"' + name.replace(" ", "_").replace('"', "") + '"'


def logs_to_sqlite(logs: list[str | Path], database: str | Path) -> int:
    """Append the experiments of `logs` to a Planner Arena database; returns the runs added."""
    con = sqlite3.connect(str(database))
    added = 0
    try:
        for statement in SCHEMA:
            con.execute(statement)
        for path in logs:
            exp = read_log(path)
            cur = con.execute(
                "INSERT INTO experiments (name, totaltime, timelimit, memorylimit, runcount, version, hostname, cpuinfo,"
                " date, seed, setup) VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                (exp["name"], exp["totaltime"], exp["timelimit"], exp["memorylimit"], exp["runcount"], exp["version"],
                 exp["hostname"], exp["cpuinfo"], exp["date"], exp["seed"], exp["setup"]))
            exp_id = cur.lastrowid
            for enum, values in exp["enums"].items():
                con.executemany("INSERT OR IGNORE INTO enums VALUES (?,?,?)", [(enum, i, v) for i, v in enumerate(values)])
            for planner in exp["planners"]:
                settings = "\n".join(planner["settings"])
                row = con.execute("SELECT id FROM plannerConfigs WHERE name=? AND settings=?",
                                  (planner["name"], settings)).fetchone()
                planner_id = row[0] if row else con.execute(
                    "INSERT INTO plannerConfigs (name, settings) VALUES (?,?)", (planner["name"], settings)).lastrowid
                _add_columns(con, "runs", planner["properties"])
                _add_columns(con, "progress", planner["progress_properties"])
                for k, run in enumerate(planner["runs"]):
                    names = ["experimentid", "plannerid"] + [_column(n) for n in run]
                    values = [exp_id, planner_id] + [None if isinstance(v, float) and math.isnan(v) else v
                                                     for v in run.values()]
                    run_id = con.execute(f"INSERT INTO runs ({', '.join(names)}) VALUES ({', '.join('?' * len(names))})",
                                         values).lastrowid
                    added += 1
                    for sample in planner["progress"][k] if k < len(planner["progress"]) else []:
                        cols = ["runid"] + [_column(n) for n in sample]
                        con.execute(f"INSERT OR IGNORE INTO progress ({', '.join(cols)}) VALUES "
                                    f"({', '.join('?' * len(cols))})", [run_id] + list(sample.values()))
        create_views(con)
        con.commit()
    finally:
        con.close()
    return added


def _add_columns(con, table: str, properties) -> None:
    existing = {r[1] for r in con.execute(f"PRAGMA table_info({table})")}
    for name, kind in properties:
        column = name.replace(" ", "_").replace('"', "")
        if column not in existing:
            sql_type = "INTEGER" if kind in ("BOOLEAN", "ENUM") else kind
            con.execute(f"ALTER TABLE {table} ADD COLUMN {_column(name)} {sql_type}")
            existing.add(column)
