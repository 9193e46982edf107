//! A forced-choice comparison protocol (`[comparison]`: pairs of methods at focus
//! distances, each pair shown in both orders) validated into a `Protocol` whose trials
//! are comparisons. The accommodation schema and the checks both share are `protocol`.

use std::path::Path;

use super::RecordError;
use super::protocol::{Comparison, Fields, Order, PairTiming, Protocol, ProtocolFields, Timing};
use super::protocol_header::ProtocolHeader;
use super::protocol_raw::RawComparisonProtocol;
use crate::optics::method::Method;

impl Protocol {
    pub(super) fn comparison(
        path: &Path,
        text: &str,
        raw: RawComparisonProtocol,
    ) -> Result<Protocol, RecordError> {
        let f = Fields::new(path, text);
        let header =
            ProtocolHeader::parse(&f, &raw.name, raw.description, &raw.stimuli, &raw.seed)?;
        let t = &raw.timing;
        let pair = PairTiming {
            ball_s: f.duration(&t.ball_s, "timing.ball_s")?,
            first_s: f.duration(&t.first_s, "timing.first_s")?,
            gap_s: f.duration(&t.gap_s, "timing.gap_s")?,
            second_s: f.duration(&t.second_s, "timing.second_s")?,
            after_s: f.duration(&t.after_s, "timing.after_s")?,
        };
        let c = &raw.comparison;
        let focus = c.focus_d.get_ref();
        if focus.is_empty()
            || focus
                .iter()
                .any(|d| !(d.is_finite() && (0.0..=10.0).contains(d)))
        {
            return Err(f.invalid(
                c.focus_d.span(),
                "comparison.focus_d",
                "needs one or more distances of 0 to 10 D".into(),
            ));
        }
        // The rendered methods (Real Change moves the lens; it is not rendered).
        let method = |m: &str| Method::parse(m).filter(|m| *m != Method::RealChange);
        let mut pairs = Vec::new();
        for [a, b] in c.pairs.get_ref() {
            let pair = match (method(a), method(b)) {
                (Some(x), Some(y)) if x != y => (x, y),
                _ => {
                    return Err(f.invalid(
                        c.pairs.span(),
                        "comparison.pairs",
                        format!(
                            "[{a:?}, {b:?}] must be two different methods of conventional, \
                             chromablur and reverse"
                        ),
                    ));
                }
            };
            if pairs.iter().any(|&(x, y)| (x, y) == pair || (y, x) == pair) {
                return Err(f.invalid(
                    c.pairs.span(),
                    "comparison.pairs",
                    format!("lists {a} and {b} twice"),
                ));
            }
            pairs.push(pair);
        }
        if pairs.is_empty() {
            return Err(f.invalid(
                c.pairs.span(),
                "comparison.pairs",
                "needs at least one pair".into(),
            ));
        }
        let low_contrast = *c.low_contrast.get_ref();
        if !(low_contrast.is_finite() && low_contrast > 0.0 && low_contrast < 1.0) {
            return Err(f.invalid(
                c.low_contrast.span(),
                "comparison.low_contrast",
                format!("must be above 0 and below 1, got {low_contrast}"),
            ));
        }
        let repeats = f.count(&c.repeats, "comparison.repeats", (1, 10_000))?;
        let orders = if c.both_orders { 2 } else { 1 };
        let trials = focus.len() * pairs.len() * orders * repeats;
        if let Some(expected) = &raw.trials
            && *expected.get_ref() != trials as i64
        {
            return Err(f.invalid(
                expected.span(),
                "trials",
                format!(
                    "says {} trials, but {} distances × {} pairs × {orders} orders × {repeats} \
                     repeats are {trials}",
                    expected.get_ref(),
                    focus.len(),
                    pairs.len()
                ),
            ));
        }
        let (break_every, break_between_blocks) = f.breaks(&raw.breaks)?;
        if break_between_blocks {
            return Err(f.invalid(
                c.focus_d.span(),
                "breaks.between_blocks",
                "a comparison protocol is one shuffled block".into(),
            ));
        }
        Ok(Protocol {
            header,
            fixation_d: focus[0],
            timing: Timing {
                fixation_s: pair.ball_s,
                stimulus_s: pair.first_s + pair.gap_s + pair.second_s,
                blank_s: pair.after_s,
                pair: Some(pair),
                steady: None,
            },
            order: Order::Full,
            break_every,
            break_between_blocks,
            conditions: Vec::new(),
            comparison: Some(Comparison {
                focus_d: focus.clone(),
                pairs,
                both_orders: c.both_orders,
                repeats,
                low_contrast,
                question: c.question.clone().unwrap_or_else(|| {
                    "Which looked more realistically 3-D? Left arrow: the first. Right arrow: \
                     the second."
                        .into()
                }),
                focus_line: f.line(c.focus_d.span()),
            }),
            trials,
            fixation_line: f.line(c.focus_d.span()),
        })
    }
}
