"""pytest configuration for `pytest --nbval-lax notebooks` (make test).

The student versions in student/ raise NotImplementedError at every blank by design, so nbval must not run them;
tests/test_student_notebooks.py checks instead that they are up to date with the solution notebooks here.
"""
collect_ignore = ["student"]
