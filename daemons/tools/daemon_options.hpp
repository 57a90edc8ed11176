#pragma once
// The command line both daemon executables share.

#include <CLI/CLI.hpp>

#include "daemons/daemon_main.hpp"

namespace qlio::daemons {

inline void add_daemon_options(CLI::App& app, DaemonOptions& o) {
  app.add_option("--link", o.link,
                 "the link: uart:DEVICE@BAUD, canbus:SOCKET[@fd], can:IFACE[@fd] or "
                 "spi:SOCKET[@SCK]")
      ->capture_default_str();
  app.add_option("--role", o.role, "spi: master or slave (default: the host masters)")
      ->check(CLI::IsMember({"master", "slave"}));
  app.add_option("--capture", o.capture, "spi: pcapng of every transfer");
  app.add_option("--isotp", o.isotp, "can: ISO-TP by qlio (the project's) or kernel (can-isotp)")
      ->check(CLI::IsMember({"qlio", "kernel"}))
      ->capture_default_str();
  app.add_option("--source", o.source, "the data: bag:PATH[,PATH...] or sim:SEQUENCE")->required();
  app.add_option("--profile", o.profile, "LIO profile name or YAML path")->capture_default_str();
  app.add_option("--mode", o.mode, "qlio or rqrs")->capture_default_str();
  app.add_option("--out", o.out_dir, "output directory")->capture_default_str();
  // The numbers are checked (NaN included) when the run is configured (daemon_main.cpp).
  app.add_option("--duration", o.duration_s, "data seconds to replay (0: all)");
  app.add_option("--speed", o.speed, "replay speed factor (> 0)");
  app.add_option("--ready-file", o.ready_file, "written once the link is open");
  app.add_option("--ping-period", o.ping_period_s,
                 "co-processor: seconds between clock-offset pings (0: none)")
      ->capture_default_str();
}

}  // namespace qlio::daemons
