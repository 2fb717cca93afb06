"""The run's topics, named once: what the bridge writes, the log stores, and metrics, the Rerun
view and replay read. The message layouts are the log's schemas (:mod:`harness.log`)."""

PLANT = "/plant"  # every plant step: the truth, the command held, the limits in force
CONTROL = "/control"  # every control step: measured, estimated, commanded, how it all fared
EVENTS = "/events"  # what happened: start and end, faults, detections, solver fallbacks
TOPICS = (PLANT, CONTROL, EVENTS)

#: /control fields that are wall-clock times: they differ from run to run of the same
#: configuration; everything else in a log is a function of the configuration and the seed.
WALL_CLOCK_FIELDS = ("solve_time_s", "controller_time_s", "estimator_time_s")
