"""report.html: one self-contained page of a run (synth or bench) that opens offline."""
