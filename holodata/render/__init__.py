"""Pictures of the data: offscreen (which OpenGL backend works here) · video (MP4 of robot clips, with a
reference ghost) · plots (histograms and bar charts) · viewer (a clip in the browser, on viser)."""
