"""The commands that are one module each (`rig export`, `rig monitor`, `rig replay`, `rig report`,
`rig run`, `rig runs`); a command that needs several modules is a package of its own (bench,
compare, identify, margins, tune). Each registers its own subparser with `add_subparser`.

The numbers several commands share are declared here, once, as a schema section: `argument`
checks a command-line value exactly as a TOML value is checked (type, finiteness, range).
"""

from rig.schema import integer, positive, register, section

# The `rig` command's exit statuses (README, "Exit status"; rig.cli says when each is given).
EXIT_OK = 0
EXIT_STOPPED = 1
EXIT_USAGE = 2
EXIT_INTERNAL = 70  # EX_SOFTWARE (sysexits.h)

CLI = register("cli", section(
    positive("duration", "s", 86400.0, "rig run / rig monitor --duration"),
    positive("speed", "×", 1000.0, "rig replay --speed"),
    integer("jobs", 0, 256, "rig compare --jobs (0: all cores)"),
))
