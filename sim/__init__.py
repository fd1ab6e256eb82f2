"""The run time: the body, its active set, the step pipeline, level switching and output."""
