"""What a flight's recording shows: the plots, their tables and figures, and the main job
(`activeteleop report`)."""
