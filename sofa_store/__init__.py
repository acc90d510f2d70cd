"""The SOFA store: visual dictionary, word observations, rank aggregation, intervals, SQLite persistence."""
