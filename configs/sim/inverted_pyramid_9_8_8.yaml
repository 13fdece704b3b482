# Thesis method: the inverted_pyramid_9_8_8 pattern (THESIS.md §6), fitted at every position; the
# placement with the lowest heuristic cost K is measured, then the plume is reconstructed.
name: inverted_pyramid_9_8_8
seed: 1
beams: 6000
scenario: {map: M0-0, plume: centred}
strategy:
  kind: pattern
  patterns: [inverted_pyramid_9_8_8]
