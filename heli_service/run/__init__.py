"""One run: the signal table, the result, the plant it runs on, safety and the sample loop."""
