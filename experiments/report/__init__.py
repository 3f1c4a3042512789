"""What a run folder shows: the analysis (metrics over the trial tables), the prose conclusion,
the HTML page and its plots, replay videos, exports for other tools, the browser check."""
