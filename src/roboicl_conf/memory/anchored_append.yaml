# The paper's anchors plus an append-only LIVE tail: each request extends the previous one, so a
# provider's prompt cache reuses it; the tail compacts (folds into a gap) every `tail` interactions.
name: anchored_append
tail: null              # interactions per tail before it compacts; null: B (memory_slots)
gap_chunks: null        # omitted chunks each gap lists with their notes (the latest); null: every one
