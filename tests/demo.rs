//! `adsim demo`: the README's main job on the committed sample run.

use crate::util::Adsim;

#[test]
fn demo_calibrates_the_sample_run_and_fixes_the_heading() {
    let out = Adsim::new(["demo"]).ok();
    for needle in ["bias x", "scale", "heading", "rms"] {
        assert!(out.contains(needle), "demo output lacks {needle:?}:\n{out}");
    }
}
