name: full
gap_chunks: null        # omitted chunks each gap lists with their notes (the latest); null: every one
