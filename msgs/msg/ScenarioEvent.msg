# A scenario event as applied by the simulator. Published on /grid/events when it takes effect.

std_msgs/Header header     # stamp = simulation time at which the event took effect
string kind                # "line_outage" | "line_restore" | "bus_fault" | "fault_clear" | "load_shed"
uint32 bus                 # bus number (faults, load shedding), 0 when not used
uint32 from_bus            # branch ends (line events), 0 when not used
uint32 to_bus
float64 value              # fault impedance magnitude (pu) or shed fraction (0..1); NaN when not used
string description         # human readable summary
