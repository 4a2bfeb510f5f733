"""Files in and out: scenario files, outputs, figures and batch runs."""
