"""`openhype sweep`: the paper's ablation tables as config sweeps over scenes and seeds.

Convention: `grid` (which keys vary, the presets) needs only the config and answers at once; `plan`
(run directories, units, chains), `tasks` (one step of a chain), `executors` (in this process or on Ray),
`progress` and `report` (sweep.json, sweep.md, plots) do the work; `runner.run_sweep` composes them.
Nothing is imported here, so checking a grid stays instant.
"""
