// SMAC battle replays: episodes of the combat simulator recorded frame by frame (one frame per
// agent step) into ONE self-contained HTML file — the frames as JSON inside the page, drawn on a
// canvas by our own small player script (replay_page.cpp). No network, no external scripts.
#pragma once

#include <cstdint>
#include <string>

#include "apps/render/env_batch.h"

namespace matgat::render {

struct ReplayOptions {
  std::string map = "3m";          // SMAC map name
  std::string policy = "random";   // random (uniform over available actions) | stop
  std::string checkpoint;          // play this trained policy greedily instead (file or run dir)
  std::string graph = "sight";     // the agent graph drawn on request: sight | full | los
  uint64_t seed = 1;
  int episodes = 1;
};

struct Replay {
  std::string html;
  int frames = 0;
  int episodes_won = 0;
};

class ActionSource;

// Episode k of the replay is the first episode of env k (a batch of `episodes` envs, offset 0).
Replay record_smac_replay(const ReplayOptions& opt);
// Records the batch's episodes played by `source`, each up to and including its terminal frame.
Replay record_smac_replay(const EpisodeBatch& batch, ActionSource& source, const std::string& title);

// The player page around `json` (the replay data); exposed for tests of the page itself.
std::string replay_page(const std::string& title, const std::string& json);

}  // namespace matgat::render
