"""The one stop signal of the library.

A long run (a funnel test, a press, a settled bed, a diagnosis, a campaign run in this
process) polls the caller's ``should_stop()`` and, once it turns true, saves what it has
(checkpoint, finished runs) and raises :class:`Stopped`.  The library knows nothing of jobs;
whoever runs it as a job turns :class:`Stopped` into its own cancellation.
"""


class Stopped(RuntimeError):
    """The caller's should_stop() turned true; the run ended early (nothing finished is lost)."""
