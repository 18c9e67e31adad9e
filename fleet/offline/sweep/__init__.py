"""Parameter sweeps of the batch simulator on Dask: the grid (`grid`), one run as a task (`task`), the rows on disk
(`store`), the cluster and the loop over finished runs (`cluster`), the rows as settings and objectives (`study`),
the report's tables (`report`) and figures (`figures`)."""
