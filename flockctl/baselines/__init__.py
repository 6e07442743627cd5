"""Static controllers and what scores them (docs/model.md §6): constant gains (``constant``),
the search for the best constant gains (``tuner``), and scripted strategies under the
configured reward (``audit``)."""
