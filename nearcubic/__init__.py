"""The `nearcubic` application: the command line and the workflows behind it.

The command line (``nearcubic …``, ``python -m nearcubic``) is the private package
``nearcubic._cli``, one module per subcommand (the only place that parses arguments). The
application workflows it runs are public namespaces, usable without the command line:

* :mod:`nearcubic.pipeline` — offline: logs → decoded samples → smoother → tables and summary.
* :mod:`nearcubic.fleet` — many or long logs in parallel on Dask (optional extra
  ``nearcubic[dask]``), equal to the serial run.
* :mod:`nearcubic.plot` — figures of estimates, truth and errors (matplotlib, Agg).
* :mod:`nearcubic.schema` — the columns of the estimate and truth files (:mod:`ingest.schema`
  under the application's name).
"""

__version__ = "0.1.0"
