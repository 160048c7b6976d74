"""The run engine, in the order a run uses it:

- :mod:`.plan`: the plan and the resume state (the sequences, their input digests, which are done,
  ``OUT/.state`` and ``run.json``).
- :mod:`.stages`: the stage builders (the segmenter and the flow method a run's settings name, one
  per process) and what produced each stage; :mod:`.weights`: the models' weights files, what is
  missing and what each holds.
- :mod:`.sequence`: one sequence's annotation, from its frames to its files and ``done.json``;
  :mod:`.threads`: its thread plumbing (the look-ahead, the background writer, the stage timer).
- :mod:`.runner`: the run, with its shards and jobs.
- :mod:`.merge`: the dataset-wide files, written once every sequence is done.
- :mod:`.lock`: the locks that keep runs and shards apart; :mod:`.workers`: worker processes that
  stop with the main one.
"""

from vis_annotate import lazy_face

__getattr__, __all__ = lazy_face(
    __name__,
    {
        "runner": ["STATE", "RunSummary", "parse_shard", "run"],
        "plan": ["PlannedSequence", "RunPlan", "build_plan", "recorded_config"],
        "sequence": ["annotate_sequence", "annotate_sequences"],
        "lock": ["Lock", "LockedError", "acquire"],
    },
)
