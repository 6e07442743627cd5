"""Studies: a grid of training runs over seeds, worlds and drone counts, run on this machine
or a Ray cluster (``plan``, ``engines``), and reports across training seeds (``report``)."""
