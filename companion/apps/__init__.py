"""The applications, each a thin composition of io, pipeline and output: ``run`` (the live
companion), ``replay``, ``calibrate``, ``demo``, ``bench`` (with ``bench_replay``,
``bench_live`` and ``compare``), and ``cli``, the ``heightfuse`` command that dispatches
to them."""
