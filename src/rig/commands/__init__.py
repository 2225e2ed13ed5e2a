"""The commands that are one module each (`rig export`, `rig monitor`, `rig replay`, `rig report`,
`rig runs`); a command that needs several modules is a package of its own (bench, compare,
identify, margins, tune)."""
