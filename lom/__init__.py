"""Pure domain of the LOM server: the six models of a node, their rules, no I/O."""
