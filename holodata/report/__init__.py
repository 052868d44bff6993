"""`holo report`: one self-contained HTML page about a run. html (the page and its parts) · run (the sections
about a `holo run` folder). The sections about `holo eval` folders are holotrain's
(`holotrain.evaluation.page`)."""
