"""Cost of the recorder's write policy: per message, and per chunk handed to the OS.

Replays the messages of a real recording (a short situation 1 run, recorded in
process first, replayed ten times) through ``McapLog`` into a file in a
temporary directory, with and without an ``os.fsync`` after each chunk, and
prints one JSON line per policy: the median time per message (the chunk writes
included), the median time of one chunk write, the chunks written, and the most
a kill at any instant would have lost (records of the open chunk), measured by
reading the file back with the standard reader every ten messages.

    .venv/bin/python benchmarks/bench_recording.py [--repeats 5] [--dir DIR]
"""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mcap.reader import make_reader  # noqa: E402

from pcm_lib.scenario import builtin_path  # noqa: E402
from services.runtime.inproc import run_inproc  # noqa: E402
from services.runtime.node import RunSpec  # noqa: E402
from services import recorder  # noqa: E402
from services.runtime.recorder import McapLog, read_messages  # noqa: E402


def sample_messages(folder: Path) -> list[tuple[str, bytes]]:
    scenario = folder / "s1.toml"
    scenario.write_text(builtin_path("situation1").read_text().replace("iterations = 70", "iterations = 20", 1))
    spec = RunSpec(str(scenario), "dp3", 0, "bench", folder / "sample")
    asyncio.run(run_inproc(spec, quiet=True))
    return [(t, d) for t, _, _, d in read_messages(spec.out / "run.mcap")] * 10  # 200 ticks' worth


def timed_chunk_writes() -> list[float]:
    """Wrap the sink's flush to time each chunk write."""
    times: list[float] = []
    flush = recorder._Sink.flush

    def timed(self, end=recorder.END):
        t0 = time.perf_counter()
        flush(self, end)
        times.append(time.perf_counter() - t0)

    recorder._Sink.flush = timed
    return times


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dir", help="where the files are written (default: a temporary directory)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(dir=args.dir) as d:
        folder = Path(d)
        msgs = sample_messages(folder)
        chunk_times = timed_chunk_writes()
        for fsync in (False, True):
            per_msg, per_chunk, chunks = [], [], 0
            for r in range(args.repeats):
                chunk_times.clear()
                log = McapLog(folder / f"run-{fsync}-{r}.mcap", fsync=fsync)
                t0 = time.perf_counter()
                for topic, data in msgs:
                    log.write(topic, data)
                log.close()
                per_msg.append((time.perf_counter() - t0) / len(msgs))
                per_chunk.extend(chunk_times)
                chunks = log.chunks
            worst = 0
            log = McapLog(folder / f"loss-{fsync}.mcap", fsync=fsync, flush_s=3600)
            for i, (topic, data) in enumerate(msgs):
                log.write(topic, data)
                if i % 10 == 0 or i == len(msgs) - 1:
                    raw = log.path.read_bytes()
                    got = sum(1 for _ in make_reader(io.BytesIO(raw)).iter_messages(log_time_order=False))
                    worst = max(worst, sum(31 + len(p) for _, p in msgs[got: i + 1]))
            log.close()
            print(json.dumps({"bench": "recording", "fsync": fsync, "messages": len(msgs),
                              "mean_payload_bytes": round(statistics.mean(len(p) for _, p in msgs)),
                              "median_us_per_message": round(statistics.median(per_msg) * 1e6, 1),
                              "median_ms_per_chunk_write": round(statistics.median(per_chunk) * 1e3, 3),
                              "chunks": chunks, "max_loss_bytes_at_a_kill": worst,
                              "bound_bytes": recorder.CHUNK_BYTES}), flush=True)


if __name__ == "__main__":
    main()
