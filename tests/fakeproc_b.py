from fakeproc import main_b as main  # noqa: F401
