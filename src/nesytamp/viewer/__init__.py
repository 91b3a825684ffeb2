"""Viewing finished tasks: a task gathered from its run (``task_view``) and written as a Rerun
recording (``rerun_log``), read back by Rerun's own reader (``rrd``)."""
