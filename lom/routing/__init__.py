"""Routes over the adjacency models: the graph in flat arrays, exact searches, spoken steps."""
