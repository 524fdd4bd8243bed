# A scenario event as applied by the simulator, or a report (an intrusion, a clamped input).
# Published on /grid/events when it takes effect.

std_msgs/Header header     # stamp = simulation time at which the event took effect
uint8[16] run_id           # the run it belongs to: readers ignore, and count, another run's
string kind                # "line_outage" | "line_restore" | "bus_fault" | "fault_clear" | "load_shed";
                           # reports: "intrusion", "input_clamped" (simulator), "measurement_intrusion"
                           # (a controller: a sample refused as not genuine)
uint32 bus                 # bus number (faults, load shedding), 0 when not used
uint32 from_bus            # branch ends (line events), 0 when not used
uint32 to_bus
float64 value              # fault impedance magnitude (pu) or shed fraction (0..1); NaN when not used
string description         # human readable summary
