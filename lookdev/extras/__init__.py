"""Outside the core: test helpers (``synth``: tiny packets written from meshes) and the Mitsuba 3
bridge that renders the reference packets (``pip install .[references]``)."""
