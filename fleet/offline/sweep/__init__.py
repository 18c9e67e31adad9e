"""Parameter sweeps of the batch simulator on Dask: the grid (`grid`), one run as a task (`task`), the rows on disk
(`store`), the cluster and the loop over finished runs (`cluster`), the figures and tables read from the rows
(`report`)."""
