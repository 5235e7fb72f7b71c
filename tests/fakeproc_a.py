from fakeproc import main_a as main  # noqa: F401
