"""Per-stage artifact writers: ``<stage>.write(result, inputs, folder)`` writes files other than result.npz."""
