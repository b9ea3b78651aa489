// batlab landing page: play a chef yourself beside an agent (filled in by the play-it-yourself work).
"use strict";
