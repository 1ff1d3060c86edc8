"""The engine: work units, sharding, run state and resume, executors, merging, validation.

It is handed a `Job` (steps in order, the seed, the source, settings; see `job`) and an
`Executor` (`executors`), and it moves object ids, Arrow tables and files. It knows nothing of
geometry, imports no stage and never reads the recipe: `deformgrasp.app.wiring` builds the job.

- `runner.run`: run the selected steps over the selected objects, resumably;
- `worker.run_chunk`: one work unit (a chunk of objects through one step), wherever it runs;
- `store`: the output folder's layout and atomic writes; `plan`: parameter hashes and conflicts;
- `finalize`: merge chunks into shards and write the realized manifest; `validate`, `status`.
"""
