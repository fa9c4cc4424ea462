"""A plugin module whose import raises something other than ImportError."""

raise RuntimeError("this plugin is broken at import")
