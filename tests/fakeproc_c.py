from fakeproc import main_c as main  # noqa: F401
