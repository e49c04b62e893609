//! Synthetic VoD generator (`vod-synth`): placeholder until the generator lands.
