"""Recording and reading episodes: typestore, bag writer, the recorder, readers, dataset, analysis."""
