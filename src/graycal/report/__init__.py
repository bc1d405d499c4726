"""Reports rendered from result records (terminal tables; HTML later)."""
