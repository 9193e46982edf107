//! A forced-choice trial on the runner's timeline: the two intervals, the question and the
//! answer, journaled as `choice`.

use super::{Runner, Stop, s_to_ns};
use crate::hardware::display::{Awaiting, ChoiceAsked, Screen, SubjectKey};
use crate::optics::method::Method;
use crate::record::event::{Choice, JournalEvent as J};
use crate::record::journal::Event;
use crate::record::protocol::PairTiming;
use crate::record::schedule::{Shown, Trial};

impl Runner<'_> {
    /// A comparison trial: the fixation ball with the low-contrast scene, the first
    /// stimulus, low contrast, the second, low contrast, then the question until a choice
    /// key. The lens holds the focus distance throughout.
    pub(super) fn run_comparison(
        &mut self,
        t: &Trial,
        shown: &Shown,
        pair: PairTiming,
        attempt: usize,
    ) -> Result<(), Stop> {
        let start_ns = self.start_trial(t, attempt)?;
        self.set_lens(Some(t.trial), t.lens_power_d, "focus")?;
        let ball = self.show(t.trial, "ball", Screen::image(&shown.first_low), start_ns)?;
        let first = self.phase(
            t.trial,
            "first",
            Screen::image(&t.stimulus),
            ball + s_to_ns(pair.ball_s),
        )?;
        let gap = self.phase(
            t.trial,
            "gap",
            Screen::image(&shown.second_low),
            first + s_to_ns(pair.first_s),
        )?;
        let second = self.phase(
            t.trial,
            "second",
            Screen::image(&shown.second),
            gap + s_to_ns(pair.gap_s),
        )?;
        let after = self.phase(
            t.trial,
            "after",
            Screen::image(&shown.second_low),
            second + s_to_ns(pair.second_s),
        )?;
        let first_method = t.method.unwrap_or(Method::Conventional);
        self.devices.keys.ask(&ChoiceAsked {
            first_image: t.stimulus.clone(),
            second_image: shown.second.clone(),
            focus_d: t.stimulus_demand_d,
        });
        let question = self.phase(
            t.trial,
            "choice",
            Screen::Choice,
            after + s_to_ns(pair.after_s),
        )?;
        let press = self.answer(Awaiting::Choice)?;
        let (chosen, method) = if press.key == SubjectKey::First {
            ("first", first_method)
        } else {
            ("second", shown.second_method)
        };
        let choice = Choice {
            trial: t.trial,
            pairing: t.condition.clone(),
            focus_d: t.stimulus_demand_d,
            first_method: first_method.name().to_string(),
            second_method: shown.second_method.name().to_string(),
            chosen: chosen.to_string(),
            chosen_method: method.name().to_string(),
            pressed_ns: press.t_ns,
            response_s: press.t_ns.saturating_sub(question) as f64 * 1e-9,
        };
        self.log(Event::at(self.now(), J::Choice(choice)))?;
        let blank_ns = self.show(t.trial, "blank", Screen::Blank, self.now())?;
        self.end_trial(t.trial, first, Some(blank_ns))
    }
}
