"""kemp's command-line tools (the console scripts of pyproject.toml): they compose the library's packages."""

from kemp_cli import _exit  # noqa: F401  (first: its exit handler must be registered before any other module's)
