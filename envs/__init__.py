"""The GE-21 engine, the paper's GE-21 GPS design, the Gymnasium environments built on them and
the task an isolator watches (:class:`fdigym.envs.task.Task`)."""
