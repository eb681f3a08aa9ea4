//! Channel levels and how long each has been lit, kept in step with the board's outputs.

use crate::{Board, MAX_CHANNELS};
use rgbn_protocol::NO_CHANNEL;

pub(crate) struct Lights {
    count: u16,
    levels: [u16; MAX_CHANNELS],
    on_since_us: [u64; MAX_CHANNELS],
    lit_count: u16,
}

impl Lights {
    pub(crate) fn new(count: u16) -> Self {
        Self {
            count,
            levels: [0; MAX_CHANNELS],
            on_since_us: [0; MAX_CHANNELS],
            lit_count: 0,
        }
    }

    pub(crate) fn count(&self) -> u16 {
        self.count
    }

    pub(crate) fn lit_count(&self) -> u16 {
        self.lit_count
    }

    pub(crate) fn levels(&self) -> &[u16] {
        &self.levels[..usize::from(self.count)]
    }

    pub(crate) fn level(&self, channel: u16) -> u16 {
        self.levels.get(usize::from(channel)).copied().unwrap_or(0)
    }

    /// The lowest lit channel and its level, or [`NO_CHANNEL`] and 0.
    pub(crate) fn lowest_lit(&self) -> (u16, u16) {
        self.levels()
            .iter()
            .position(|&l| l > 0)
            .map_or((NO_CHANNEL, 0), |i| (i as u16, self.levels[i]))
    }

    /// Set one channel. A channel that stays lit keeps its start time: re-sending the
    /// same light must not extend its on-time past the cap.
    pub(crate) fn set<B: Board>(&mut self, board: &mut B, channel: u16, level: u16, now_us: u64) {
        let i = usize::from(channel);
        if channel >= self.count {
            return;
        }
        let was_lit = self.levels[i] > 0;
        let lit = level > 0;
        match (was_lit, lit) {
            (false, true) => {
                self.on_since_us[i] = now_us;
                self.lit_count += 1;
            }
            (true, false) => self.lit_count -= 1,
            _ => {}
        }
        if self.levels[i] != level {
            self.levels[i] = level;
            board.set_level(channel, level);
        }
    }

    /// Every channel off. Writes every output, lit or not, so that the board is in a
    /// known state even if an earlier write was lost (e.g. at boot).
    pub(crate) fn all_off<B: Board>(&mut self, board: &mut B) {
        for channel in 0..self.count {
            board.set_level(channel, 0);
        }
        self.levels = [0; MAX_CHANNELS];
        self.lit_count = 0;
    }

    /// Every channel but `keep` off. The kept channel keeps its start time, so that a
    /// host re-sending "light n, alone" cannot extend n's on-time.
    pub(crate) fn all_off_except<B: Board>(&mut self, board: &mut B, keep: u16) {
        for channel in 0..self.count {
            if channel != keep {
                self.set(board, channel, 0, 0);
            }
        }
    }

    /// Turn off every channel lit for `max_on_time_us` or longer; true if any was.
    pub(crate) fn cut_overdue<B: Board>(&mut self, board: &mut B, now_us: u64, max_on_time_us: u64) -> bool {
        if self.lit_count == 0 {
            return false;
        }
        let mut cut = false;
        for channel in 0..self.count {
            let i = usize::from(channel);
            if self.levels[i] > 0 && now_us.saturating_sub(self.on_since_us[i]) >= max_on_time_us {
                self.set(board, channel, 0, now_us);
                cut = true;
            }
        }
        cut
    }
}
