"""BVH text: reading (read), the frame table's numbers (frames), writing (write)."""
