"""The work units: plain functions of picklable inputs, so that any executor can run them.

- `analysis.video_unit`: a whole video's one decode pass (format, eye order, shots, letterbox);
- `check.check_unit`: a shot's checks on its middle frame;
- `chunk.chunk_unit`: a chunk of an accepted shot's frames, written to OUT.

`tasks` holds what they take and return; `geometry`, `threads` and `worker` what they share
(sizes and views, threads inside a unit, what a worker process keeps between units). A unit
writes only through the `out.OutStore` its task carries.
"""
