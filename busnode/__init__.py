"""What every CAN node of this project shares: opening the bus (:mod:`busnode.bus`), the node
base with its send accounting, drain and bus-lost handling (:mod:`busnode.base`), and the
node command line (:mod:`busnode.cli`)."""
