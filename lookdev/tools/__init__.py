"""Applications on top of the model: rendering a photo, the batch report (HTML, metrics),
raw -> cooked -> rotten variants, the gallery, plots and the packet / preset checks."""
