#pragma once
// Placeholder; the link timing models land here.
