"""The data layer: datasets, buffers, the offline base class, evaluation and wrappers (knows nothing of CQL)."""
