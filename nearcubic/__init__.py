"""`nearcubic`: the command line *and* the application workflows over `fusion`, `ingest`
and `replay`.

This package is where the three libraries are put to work on files and buses; it holds
real library code (usable without the command line), not only argument parsing:

* :mod:`nearcubic.pipeline` — the offline workflow: logs → decoded samples (`ingest`) →
  :class:`fusion.AttitudeSmoother` → output table (:func:`~nearcubic.pipeline.write_table`,
  CSV/Parquet), summary, truth comparison, figure; and the inverse for ``synth`` / ``tags``:
  synthetic drives and AprilTag samples → frames or a samples CSV.
* :mod:`nearcubic.fleet` (with its private helper ``_fleet_tasks``) — the
  same on Dask: many logs, or long ones in chunks, into one Parquet dataset.
* :mod:`nearcubic.plot` — every figure the package draws (smoothing runs, saved tables,
  validation runs, the paper's Example 6.1), written atomically.
* :mod:`nearcubic.schema` — the output columns, units and frames (a re-export of
  :mod:`ingest.schema`, their one definition).
* :mod:`nearcubic.demo` — the paper's Example 6.1 energy table (``nearcubic demo``).
* ``nearcubic._cli`` — one thin module per subcommand (``add_subparser`` + ``run``: map
  the arguments to the library calls above and print); the only place that imports
  argparse. ``python -m nearcubic`` / the ``nearcubic`` script is ``nearcubic.__main__`` (the parser
  and ``main`` in ``nearcubic._cli._main``).

Where each shared rule has its one home (public names; the modules are in README "Layout"):

* encoding / decoding a frame: ``ingest`` (:func:`ingest.encode_orientations` …,
  :class:`ingest.Decoder`);
* reading / writing a log format: ``ingest`` (:data:`ingest.LOG_READERS`,
  :data:`ingest.LOG_WRITERS`, one :class:`ingest.LogFormat` per format);
* the time base: receive vs sensor time in ``ingest`` (the mapping's ``sensor_time``, applied
  by the decoder); a replay at ``speed`` × real time in :class:`replay.live.TimeBase`;
* the CSV / Parquet schema and quaternion order: :mod:`ingest.schema`
  (:mod:`nearcubic.schema`);
* the default sensor σ: ``fusion.smoother.DEFAULT_ORIENTATION_NOISE``, ``DEFAULT_GYRO_NOISE``;
* seed → synthetic drive and samples: :func:`replay.synth.simulate`;
* error vs truth: :mod:`replay.accuracy`; latency percentiles:
  :func:`replay.live.latency_percentiles`.
"""

__version__ = "0.1.0"
