"""`tofg-data mine`: scenario anchors (geometric lane changes, random frames, tags) from scenes."""
