"""The run engine: the plan and resume state, the stage builders, one sequence's annotation, the run
with its shards and jobs, the dataset-wide merge, and the locks that keep runs apart."""
