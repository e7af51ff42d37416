name: anchored
# gap_chunks: how many omitted chunks each <TRAJECTORY_GAP> lists one by one with its execution note.
# null (the reference format): every one, so no note is lost; the gap text grows by about 300
# characters per omitted chunk. A number N keeps it flat in T: totals over all omitted chunks plus
# the latest N with their notes, and the instructions say that earlier notes are not shown.
gap_chunks: null
