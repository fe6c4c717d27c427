"""`rtt chaos --cluster ADDRESS`: a campaign's runs as tasks of a Dask distributed cluster.

Why Dask and not Ray: a run is one opaque task (a subprocess tree that lasts seconds), so
all a campaign needs is "run this function somewhere, give me its result"; Dask's
`distributed` is pure Python, installs in seconds beside the rest of rtt, and a cluster is
`dask scheduler` plus `dask worker ADDRESS` on each machine. Ray brings its own object
store, dashboard and wheels of ~70 MB for features a campaign does not use.

Each task runs on a worker in a scratch directory of that machine: it gets the run and the
scenario's text (a generated team's file lives in the client's DIR), starts the run's
processes there, judges it against a fault-free run computed there, and returns the
verdict and the run's metrics.json; the client files both under DIR/runs/ID exactly as a
local campaign does, so resuming, `--rejudge`, the summary and the figures are the same.
Workers need rtt installed (the same version) and should run one task at a time
(`dask worker ADDRESS --nthreads 1`): two teams side by side on one machine load each
other, and a wall-clock run is then a load test, not a fault test.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import asdict
from pathlib import Path

from rtt.chaos import CampaignResult, ChaosRun, Verdict, execute, pending, verdict_path


CONNECT_TIMEOUT_S = 10


def _scenario_text(run: ChaosRun) -> str | None:
    """The scenario file's text, or None for a shipped name (every worker has those)."""
    p = Path(run.scenario)
    return p.read_text() if p.suffix in (".yaml", ".yml") and p.is_file() else None


def remote_run(run_d: dict, scenario_text: str | None) -> tuple[dict, str | None]:
    """The task: one run on this worker; (verdict, metrics.json text or None)."""
    run = ChaosRun.of(run_d)
    with tempfile.TemporaryDirectory(prefix="rtt-chaos-") as tmp:
        out = Path(tmp)
        local = None
        if scenario_text is not None:
            local = out / "scenarios" / Path(run.scenario).name
            local.parent.mkdir(parents=True)
            local.write_text(scenario_text)
        v = execute(run, out, scenario=str(local) if local else None)
        try:
            metrics = (out / "runs" / run.id / "metrics.json").read_text()
        except OSError:
            metrics = None
    return v.to_dict(), metrics


def run_on_cluster(runs: list[ChaosRun], out: Path, address: str,
                   progress=None) -> CampaignResult:
    """Runs what has no verdict yet as tasks of the cluster at `address`; Ctrl-C cancels
    what has not finished (the verdicts on disk stay)."""
    from distributed import Client, as_completed

    from rtt.bench import write_atomic

    res, todo = pending(runs, out)
    # Connect before drawing anything: a wrong address is one line, not a bar and a line.
    with Client(address, timeout=f"{CONNECT_TIMEOUT_S}s") as client:
        if progress:
            progress(res.skipped, len(runs), res)
        futures = {client.submit(remote_run, asdict(r), _scenario_text(r), pure=False,
                                 key=f"rtt-chaos-{r.id}-{r.seed}"): r for r in todo}
        try:
            for fut in as_completed(futures):
                run = futures[fut]
                verdict, metrics = fut.result()
                if metrics is not None:
                    write_atomic(out / "runs" / run.id / "metrics.json", metrics)
                v = Verdict(**verdict)
                write_atomic(verdict_path(out, run), json.dumps(v.to_dict()))
                res.verdicts.append(v)
                res.ran += 1
                if progress:
                    progress(res.ran + res.skipped, len(runs), res)
        except KeyboardInterrupt:
            res.interrupted = True
            client.cancel(list(futures))
            return res
    order = {r.id: n for n, r in enumerate(runs)}
    res.verdicts.sort(key=lambda v: order.get(v.run["id"], 0))
    return res

