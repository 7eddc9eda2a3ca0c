"""The ``koopjax`` command line (impure shell: argument parsing, files, progress)."""
