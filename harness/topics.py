"""The run's topics, named once: what the bridge writes, the log stores, and metrics, the Rerun
view and replay read. The message layouts are the log's schemas (:mod:`harness.log`)."""

PLANT = "/plant"  # every plant step: the truth, the command held, the limits in force
CONTROL = "/control"  # every control step: measured, estimated, commanded, how it all fared
EVENTS = "/events"  # what happened: start and end, faults, detections, solver fallbacks
TOPICS = (PLANT, CONTROL, EVENTS)

#: The /control record's one key for the step's wall-clock times (s, by name: the bridge's
#: "controller" and "estimator", the components' own "controller.<part>", "estimator.<part>").
WALL_CLOCK = "wall_clock_s"
#: The metadata's wall-clock fields: when the run started ("run"), how long it took ("outcome").
WALL_CLOCK_META = ("start_utc", "wall_s")
#: An /events field that is wall clock: how late a controller outside the process answered
#: past its deadline (``deadline_miss``).
WALL_CLOCK_EVENT = ("lateness_s",)
#: Every wall-clock key of a log: they differ from run to run of the same configuration;
#: everything else in a log is a function of the configuration and the seed (but for a run
#: with a deadline, ``--deadline-ms``, where the wall clock decides which steps hold).
WALL_CLOCK_FIELDS = (WALL_CLOCK, *WALL_CLOCK_META, *WALL_CLOCK_EVENT)
