"""What `holo view` shows, gathered from files: clips of HoloMotion and HumanMotion NPZs, motion databases,
`holo run` catalogs and `holo eval` folders (`sources`), with the score's per-frame findings (`frames`) and a
human clip's retarget targets (`human`). `holodata.render.viewer` draws them."""
