"""The hardware commands' flags, printing, tables, figures and file writing."""
