"""Measuring flights: evaluation of any controller on seeded episodes (``evaluation``), the
metrics of docs/model.md §7 (``metrics``, compiled in ``kernels``) and intervals that respect
each metric's support (``stats``)."""
