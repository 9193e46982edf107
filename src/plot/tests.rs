use super::*;

/// The runs of blank columns between the first and last inked column of what `draw`
/// writes (white on black) into an RGB buffer tall enough for text at `size_px`.
fn gaps_px(size_px: f64, draw: impl FnOnce(&mut [u8], (u32, u32))) -> Vec<usize> {
    let (width, height) = (1600usize, (size_px * 2.0) as usize);
    let mut rgb = vec![0u8; width * height * 3];
    draw(&mut rgb, (width as u32, height as u32));
    let inked: Vec<bool> = (0..width)
        .map(|x| (0..height).any(|y| rgb[(y * width + x) * 3] > 40))
        .collect();
    let first = inked.iter().position(|&i| i).expect("the text is drawn");
    let last = inked.iter().rposition(|&i| i).unwrap();
    let mut gaps = Vec::new();
    let mut run = 0;
    for &i in &inked[first..=last] {
        if i && run > 0 {
            gaps.push(run);
        }
        run = if i { 0 } else { run + 1 };
    }
    gaps
}

fn through<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, text: &str, size_px: f64) {
    let style = TextStyle::from(("sans-serif", size_px).into_font()).color(&WHITE);
    root.draw_text(text, &style, (10, 10)).unwrap();
    root.present().unwrap();
}

/// How many gaps in `text` drawn at `size_px` are at least half as wide as a space.
fn space_wide_gaps(size_px: f64, text: &str, fixed: bool) -> (usize, usize) {
    fn draw(text: &str, size_px: f64, fixed: bool) -> impl FnOnce(&mut [u8], (u32, u32)) + '_ {
        move |rgb: &mut [u8], size: (u32, u32)| {
            let backend = BitMapBackend::with_buffer(rgb, size);
            if fixed {
                through(Glyphs(backend).into_drawing_area(), text, size_px)
            } else {
                through(backend.into_drawing_area(), text, size_px)
            }
        }
    }
    let space = gaps_px(size_px, draw("n n", size_px, fixed))[0];
    let wide = gaps_px(size_px, draw(text, size_px, fixed))
        .into_iter()
        .filter(|&g| 2 * g >= space)
        .count();
    (wide, space)
}

#[test]
fn letters_inside_a_word_sit_at_their_advance() {
    register_fonts();
    // The axis labels as the figures draw them; at every size only the spaces leave a
    // gap half a space wide.
    let text = "accommodation (D), nearer positive; time from stimulus onset 1.0 \u{2212}0.6";
    let spaces = text.matches(' ').count();
    for size_px in [15.0, 18.0, 22.0, 31.0] {
        let (wide, space) = space_wide_gaps(size_px, text, true);
        assert!(space >= 3, "a space is {space} px at {size_px} px");
        assert_eq!(wide, spaces, "gaps inside words at {size_px} px");
    }
    // plotters' own layout, for the record: it drops each glyph's left bearing and
    // truncates the pen position, which opens gaps inside words ("n earer", "stimulu s");
    // this test must see that.
    let (wide, _) = space_wide_gaps(15.0, text, false);
    assert!(
        wide > spaces,
        "plotters' layout: {wide} wide gaps for {spaces} spaces"
    );
}

#[test]
fn text_size_is_the_advance_the_glyphs_are_drawn_at() {
    let (one, _) = glyphs::text_size_px("n", 40.0);
    let (three, height) = glyphs::text_size_px("nnn", 40.0);
    assert!((three - 3.0 * one).abs() < 1e-3, "{one} {three}");
    assert!(height > 30.0 && height < 50.0, "{height}");
}

#[test]
fn numbers_get_minus_signs_and_words_keep_their_hyphens() {
    assert_eq!(with_minus_signs("-0.6 D"), "\u{2212}0.6 D");
    assert_eq!(
        with_minus_signs("Real Change -1.4 D"),
        "Real Change \u{2212}1.4 D"
    );
    assert_eq!(with_minus_signs("(-.5, -2)"), "(\u{2212}.5, \u{2212}2)");
    assert_eq!(with_minus_signs("defocus-only"), "defocus-only");
    assert_eq!(with_minus_signs("px-16 x-1"), "px-16 x-1");
    assert_eq!(with_minus_signs("a - b"), "a - b");
    assert_eq!(tick_label(-1.5), "\u{2212}1.5");
    assert_eq!(tick_label(0.25), "0.25");
}

#[test]
fn a_figure_is_written_as_png_and_svg() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fig.png");
    let mut dashed = Series::line("stimulus", vec![(0.0, 0.0), (1.0, -1.0)], BLACK);
    dashed.dashed = true;
    let mut banded = Series::line(
        "median \u{b1} MAD",
        vec![(0.0, -0.5), (1.0, 0.5)],
        RGBColor(200, 60, 40),
    );
    banded.band = vec![(0.0, -0.7, -0.3), (1.0, 0.3, 0.7)];
    let panels = [Panel {
        title: "Defocus Only -0.6 D".into(),
        series: vec![dashed, banded],
    }];
    let files = grid_panels(
        &path,
        &panels,
        1,
        "time (s)",
        "accommodation (D)",
        (-1.5, 1.0),
        XScale::Linear,
    )
    .unwrap();
    assert_eq!(files, [path.clone(), dir.path().join("fig.svg")]);
    let png = image::open(&path).unwrap().to_rgb8();
    assert_eq!(png.dimensions(), (520, 440));
    let svg = std::fs::read_to_string(&files[1]).unwrap();
    assert!(svg.starts_with("<svg"), "{svg}");
    for text in [
        "Defocus Only \u{2212}0.6 D",
        "median \u{b1} MAD",
        "stimulus",
    ] {
        assert!(svg.contains(text), "no {text:?} in the SVG");
    }
    assert!(!svg.contains(">-1"), "a hyphen for a minus sign");
    // Nothing of a half-written figure is left beside it.
    let mut names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["fig.png", "fig.svg"]);
}
#[test]
fn no_row_of_a_glyph_is_skipped() {
    // A centred line's shift is half its height; per-pixel rounding of a shifted
    // coordinate that crosses zero once left a blank row through every glyph ("−" drawn
    // as "=").
    for size_px in [12.0, 15.0, 16.0, 22.0, 23.0] {
        for text in ["\u{2212}0.5", "0", "H", "|"] {
            let (w, h) = (80, 40);
            let coverage = text_coverage(w, h, &[text], size_px);
            let inked: Vec<bool> = (0..h)
                .map(|y| coverage[y * w..(y + 1) * w].iter().any(|&c| c > 0))
                .collect();
            let first = inked.iter().position(|&i| i).expect("drawn");
            let last = inked.iter().rposition(|&i| i).unwrap();
            assert!(
                inked[first..=last].iter().all(|&i| i),
                "{text:?} at {size_px} px has a blank row: {inked:?}"
            );
        }
    }
}
